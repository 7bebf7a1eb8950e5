"""The hardware path: UR arms over RTDE (``ur_rtde``), the fake controller, the arm bridge."""
