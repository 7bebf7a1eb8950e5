"""dvmc: distributed virtual model control for robots and humans sharing one workspace."""

from dvmc.errors import ConfigError, DvmcError, MessageError

__version__ = "0.1.0"
__all__ = ["ConfigError", "DvmcError", "MessageError", "__version__"]
