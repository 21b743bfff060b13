"""Error messages shown to a user: the first line of a library's exception, and flag errors
in one line."""

from __future__ import annotations

import argparse


def first_line(err: BaseException, typed: bool = False) -> str:
    """The first line of ``err``'s message, without a trailing colon (Orbax's errors go on to
    list every leaf of a tree); ``typed`` puts the exception's type name in front.

    A message-less exception gives its type name alone.
    """
    text = str(err).strip()
    line = text.splitlines()[0].rstrip(":") if text else ""
    if not line:
        return type(err).__name__
    return f"{type(err).__name__}: {line}" if typed else line


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line, ``PROG: error: MESSAGE (see --help)``,
    with status 2, instead of the usage block and the error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")
