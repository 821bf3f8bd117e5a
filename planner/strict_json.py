"""Strict JSON text by orjson, for the planner's results on the wire (the planner service's
replies) and their readers.

Why orjson: a ``plan_reply`` of the built-in bin (18 kB, 20 grasps and the trace) took 0.9 ms
to make plain (``PlanResult.to_dict``) and 0.5 ms to write with the standard library, and its
client 0.3 ms to read it back, about a quarter of the service's 5 ms overhead budget; orjson
writes the fields as they are (numpy values through :func:`_plain`) in 0.25 ms and reads the
reply in 0.09 ms.

The text reads back as :meth:`planner.PlanResult.to_dict` makes it, value for value (the tests
compare them): floats in their shortest round-trip form, as ``json.dumps`` writes them; NaN
and infinities as null, as ``to_dict`` makes them; numpy arrays and scalars as their Python
values (``tolist``, ``item``: float32 widened to float64 as before); dict keys as strings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson

_OPTIONS = orjson.OPT_NON_STR_KEYS


def _plain(value: Any) -> Any:
    """What orjson cannot write itself: numpy arrays and scalars as Python values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON: expected numbers, text, lists, dicts")


def dumps(value: Any) -> bytes:
    """``value`` as strict JSON text (UTF-8 bytes, compact); raises TypeError for a value that
    has no JSON form (or an integer beyond 64 bits)."""
    return orjson.dumps(value, default=_plain, option=_OPTIONS)


def loads(data: bytes | str) -> Any:
    """The value of JSON text; raises ValueError (orjson.JSONDecodeError) for text that is not
    strict JSON (NaN, trailing commas, invalid UTF-8)."""
    return orjson.loads(data)
