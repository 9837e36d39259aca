"""The vocabulary of untrusted-JSON validation: a typed error at a JSON path, and its words.

The catalog schema (:mod:`nerfhub.cache.schema`) and the benchmark reports
(:mod:`nerfhub.cache.lut`) both refuse bad input with one message shape,
``<json path>: <problem>`` (``variants.16[3].size_bytes: expected a non-negative
integer, got the number -1``), and the problem spells the offending value the same way
(:meth:`JSONRules.kind`). Each document names its own error class, what the empty path is
called, and how a value is quoted: a report comes from any browser, so its values are
quoted in ASCII and cut shorter than a catalog's, which nerfhub wrote itself.

Standard library only (the lean server imports this).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import NoReturn

from nerfhub.errors import InputError

__all__ = ["JSONPathError", "JSONRules", "at", "key"]


class JSONPathError(InputError):
    """A JSON document that breaks its rules; ``path`` is the JSON path at fault ("": all)."""

    def __init__(self, message: str, *, path: str = "") -> None:
        super().__init__(message)
        self.path = path


@dataclass(frozen=True)
class JSONRules:
    """How one kind of document reports what is wrong with it."""

    #: the error raised (a :class:`JSONPathError` subclass taking ``(message, path=)``)
    error: Callable[..., JSONPathError]
    #: the name of the whole document, used when the path is empty
    root: str
    #: how a value is quoted in a message (``repr``, or ``ascii`` for foreign input)
    quote: Callable[[object], str] = repr
    #: the longest quote kept whole; a longer one is cut and ends in "..."
    limit: int = 60

    def fail(self, path: str, problem: str) -> NoReturn:
        raise self.error(f"{path or self.root}: {problem}", path=path)

    def show(self, value: object) -> str:
        text = self.quote(value)
        return text if len(text) <= self.limit else text[: self.limit - 3] + "..."

    def kind(self, value: object) -> str:
        """What ``value`` is, in the words of a message: ``the number -1``, ``a list``."""
        if value is None:
            return "null"
        if isinstance(value, bool):
            return "a boolean"
        if isinstance(value, str):
            return f"the string {self.show(value)}"
        if isinstance(value, int | float):
            return f"the number {self.show(value)}"
        if isinstance(value, Mapping):
            return "an object"
        if isinstance(value, list | tuple):
            return "a list"
        return f"a {type(value).__name__} (not JSON)"


def key(path: str, name: str) -> str:
    """The path of member ``name`` of the object at ``path``."""
    return f"{path}.{name}" if path else name


def at(path: str, index: int) -> str:
    """The path of item ``index`` of the list at ``path``."""
    return f"{path}[{index}]"
