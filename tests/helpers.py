"""Assertions shared by several test modules (importable because tests/ is on sys.path)."""

from __future__ import annotations

import pytest

from dvmc.errors import ConfigError


def assert_config_error(exc: pytest.ExceptionInfo, field: str, value_text: str | None) -> None:
    """The raised error is a :class:`ConfigError` naming ``field`` (and ``value_text``, if given)
    both in its ``field`` attribute and in its message."""
    err = exc.value
    assert isinstance(err, ConfigError)
    assert err.field == field
    msg = str(err)
    assert field in msg
    if value_text is not None:
        assert value_text in msg, msg
