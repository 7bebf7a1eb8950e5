"""The ``dvmc`` command."""

from __future__ import annotations


def main(argv: list[str] | None = None) -> int:
    raise SystemExit("dvmc: not yet implemented")
