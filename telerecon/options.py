"""What a config table is written with: its error, its field helper, its value echo.

Light on purpose (no numpy, no numba, no MuJoCo): :mod:`telerecon.config` and every
stage's own config part (``local/stages/``, ``channel/links.py``) import it, and
importing the config must stay cheap.  :mod:`telerecon.config` re-exports all of it.
"""

from __future__ import annotations

import copy
import difflib
from dataclasses import field
from typing import Any


class ConfigError(ValueError):
    """Bad user input: an unknown key, a wrong type, an impossible value."""


#: a gain: one value for every joint, or a list with one per joint
Gain = float | list[float]

#: the longest user value an error message echoes whole (characters)
ECHO_MAX = 80

#: every character str.splitlines() breaks at, escaped: an echoed value stays on one line
_ONE_LINE = {ord(c): c.encode("unicode_escape").decode() for c in
             "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"}


def cut(text: str, tail: bool = False) -> str:
    """``text`` as an error message echoes it: one line of at most about :data:`ECHO_MAX`
    characters.

    A longer one is cut, marked with an ellipsis and its full length, so a
    100 000-character name or value gives a short line.  ``tail`` keeps the
    end instead of the start (for paths, whose file name is the part that tells).
    """
    text = text.translate(_ONE_LINE)
    if len(text) <= ECHO_MAX:
        return text
    keep = ECHO_MAX - 20
    cut = f"...{text[-keep:]}" if tail else f"{text[:keep]}..."
    return f"{cut} ({len(text)} chars)"


def shown(value: Any) -> str:
    """A user's value as every error message echoes it: its ``repr``, cut by :func:`_cut`."""
    try:
        text = repr(value)
    except RecursionError:  # pragma: no cover - a value nested deeper than Python recurses
        text = f"<{type(value).__name__} nested too deeply>"
    return cut(text)


def opt(default: Any, doc: str) -> Any:
    """A config field with its one-line meaning, the one ``telerecon keys`` prints.

    A list or table default is copied for every instance.
    """
    meta = {"doc": doc}
    if isinstance(default, list | dict):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    if isinstance(default, type):  # a nested table (a dataclass)
        return field(default_factory=default, metadata=meta)
    return field(default=default, metadata=meta)


def hint(word: str, candidates: list[str] | tuple[str, ...]) -> str:
    """``"; did you mean 'x'?"`` for the candidate nearest ``word``, or "" if none is near."""
    if len(word) > 4 * ECHO_MAX:  # nothing that long is a typo of a name
        return ""
    near = difflib.get_close_matches(word, candidates, n=1, cutoff=0.5)
    return f"; did you mean '{near[0]}'?" if near else ""
