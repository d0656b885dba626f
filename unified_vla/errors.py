"""The project's one error class for bad user input.

Every malformed YAML, preset override or CLI value surfaces as a ``ConfigError`` that names
where it came from (a file or a preset), the field, the offending value and what is allowed,
so a user can fix the input without reading a traceback.
"""

from __future__ import annotations

import difflib
import os
import re
from collections.abc import Iterable
from typing import Any


class ConfigError(ValueError):
    """Bad user input: names the source, the field, the value and what is allowed."""

    def __init__(
        self,
        field: str,
        value: Any,
        allowed: str,
        *,
        source: str | None = None,
        suggestions: Iterable[str] = (),
    ) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        self.source = source
        self.suggestions = list(suggestions)
        super().__init__(self._message())

    def _message(self) -> str:
        where = f"{self.source}: " if self.source else ""
        text = f"{where}field '{self.field}' has value {_short_repr(self.value)}; {self.allowed}"
        if self.suggestions:
            text += f" (did you mean: {', '.join(self.suggestions)}?)"
        return text

    def with_source(self, source: str) -> ConfigError:
        """The same error, attributed to a file or preset the caller knows about."""
        return ConfigError(
            self.field, self.value, self.allowed, source=source, suggestions=self.suggestions
        )


class TrainingDiverged(ConfigError):
    """A run whose loss, gradient norm or weights stopped being finite (or exploded): it is stopped,
    nothing non-finite is saved, and the CLI exits with its own code (``EXIT_DIVERGED``)."""

    def with_source(self, source: str) -> TrainingDiverged:
        return TrainingDiverged(self.field, self.value, self.allowed, source=source, suggestions=self.suggestions)


def unknown_name_error(kind: str, name: str, known: Iterable[str], source: str | None = None) -> ConfigError:
    """Error for an unknown embodiment/preset/... name, with the closest known names suggested."""
    known = sorted(known)
    close = difflib.get_close_matches(name, known, n=3, cutoff=0.4)
    return ConfigError(
        kind,
        name,
        f"unknown {kind}; known: {', '.join(known) if known else '(none)'}",
        source=source,
        suggestions=close,
    )


class _Enough(Exception):
    """Raised inside ``_short_repr`` once the text is longer than it will show."""


PATH_LIMIT = 1000  # a path (or a string with a "/") up to this long is shown whole, however deep its folder


def _short_repr(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters, computed only as far as it is shown.

    A YAML alias bomb expands to a value whose full repr would take hours and all memory: the plain
    containers are walked here with a character budget (shared and recursive parts included), so the
    work is bounded by ``limit`` whatever the value's expanded size. The text equals ``repr`` when it fits.
    """
    if isinstance(value, os.PathLike) or (type(value) is str and "/" in value and len(value) <= PATH_LIMIT):
        return repr(os.fspath(value) if isinstance(value, os.PathLike) else value)  # a path is shown whole: it is where to look
    parts: list[str] = []
    budget = [limit + 1]

    def emit(text: str) -> None:
        parts.append(text)
        budget[0] -= len(text)
        if budget[0] <= 0:
            raise _Enough

    def walk(item: Any, active: set[int]) -> None:
        kind = type(item)
        if kind in (str, bytes):
            emit(repr(item if len(item) <= limit else item[:limit]))
            return
        if kind not in (dict, list, tuple, set, frozenset):
            text = repr(item)
            emit(text if len(text) <= limit else text[:limit])
            return
        if id(item) in active:  # a recursive value: what repr prints for it
            emit("{...}" if kind is dict else "[...]" if kind is list else "(...)")
            return
        if kind in (set, frozenset) and not item:
            emit("set()" if kind is set else "frozenset()")
            return
        active = active | {id(item)}
        opening, closing = {dict: "{}", list: "[]", tuple: "()", set: "{}", frozenset: ("frozenset({", "})")}[kind]
        emit(opening)
        for i, element in enumerate(item.items() if kind is dict else item):
            if i:
                emit(", ")
            if kind is dict:
                walk(element[0], active)
                emit(": ")
                walk(element[1], active)
            else:
                walk(element, active)
        if kind is tuple and len(item) == 1:
            emit(",")
        emit(closing)

    try:
        walk(value, set())
    except _Enough:
        pass
    except RecursionError:  # deeper than Python's stack: what was written so far
        parts.append("...")
    text = "".join(parts)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_MISSING = "<missing>"


def from_pydantic(exc: Any, source: str | None = None) -> ConfigError:
    """Turn the first error of a ``pydantic.ValidationError`` into a ``ConfigError``.

    pydantic reports a location tuple such as ``('action_channels', 2, 'family')``; we print it
    as ``action_channels[2].family`` so it matches what the user sees in the YAML.
    """
    first = exc.errors(include_url=False)[0]
    loc = tuple(first.get("loc", ()))
    field = _format_loc(loc)
    original = (first.get("ctx") or {}).get("error")
    if isinstance(original, ConfigError):  # raised by one of our own validators
        # A field validator's loc already ends with the field it names; a model validator's loc
        # is the path of the model, to which the error's own field is relative.
        head = re.split(r"[.\[]", original.field)[0]
        if loc and loc[-1] == head:
            loc = loc[:-1]
        prefix = _format_loc(loc)
        joined = f"{prefix}.{original.field}" if prefix else original.field
        return ConfigError(
            joined, original.value, original.allowed, source=source, suggestions=original.suggestions
        )
    kind = first.get("type", "")
    if kind == "missing":
        return ConfigError(field or "(root)", _MISSING, "this field is required", source=source)
    if kind == "extra_forbidden":
        return ConfigError(field, first.get("input"), "unknown field (check the spelling)", source=source)
    message = first.get("msg", "invalid value")
    message = message.removeprefix("Value error, ")
    return ConfigError(field or "(root)", first.get("input"), message, source=source)


def _format_loc(loc: Iterable[Any]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif str(part).startswith(("function-", "literal[")):  # pydantic's internal union tags
            continue
        else:
            out += f".{part}" if out else str(part)
    return out
