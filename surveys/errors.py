"""Errors raised for bad input: each message names the file, the row or key, and the value.

The CLI prints every message of an :class:`InputError` on its own line and exits with status 2,
never with a traceback.
"""

from __future__ import annotations

__all__ = ["InputError", "ErrorCollector"]


class InputError(Exception):
    """Bad user input (a survey folder, a scenario, a fixture file, a configuration file).

    Parameters
    ----------
    messages : str or list of str
        One line per problem, each naming the file, row or key, and the offending value.
    """

    def __init__(self, messages: str | list[str]):
        if isinstance(messages, str):
            messages = [messages]
        self.messages = list(messages)
        super().__init__("\n".join(self.messages))


class ErrorCollector:
    """Collect several input problems and raise them together.

    Validation should report every problem it can find in one pass, so that the user does not
    fix one typo per run.
    """

    def __init__(self) -> None:
        self.messages: list[str] = []

    def add(self, message: str) -> None:
        self.messages.append(message)

    def __bool__(self) -> bool:
        return bool(self.messages)

    def raise_if_any(self) -> None:
        if self.messages:
            raise InputError(self.messages)
