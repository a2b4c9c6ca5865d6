"""Errors raised for bad input: each names the key, the value and what is allowed."""


class ConfigError(ValueError):
    """A scene or API value is out of range.  ``key`` names the offending entry."""

    def __init__(self, key: str, value, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key} = {value!r} is not allowed: {allowed}")


class OutputError(RuntimeError):
    """An output file that must not be written (complete, locked, or not writable); the message says what to do."""


def check_range(key, value, lo=None, hi=None, *, lo_open=False, hi_open=False):
    """Raise :class:`ConfigError` unless lo <= value <= hi (open ends optional)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(key, value, "a number is required") from None
    bad = v != v  # NaN
    if lo is not None:
        bad |= v <= lo if lo_open else v < lo
    if hi is not None:
        bad |= v >= hi if hi_open else v > hi
    if bad:
        lo_s = "-inf" if lo is None else repr(lo)
        hi_s = "inf" if hi is None else repr(hi)
        rng = ("(" if lo_open else "[") + f"{lo_s}, {hi_s}" + (")" if hi_open else "]")
        raise ConfigError(key, value, f"must lie in {rng}")
    return v
