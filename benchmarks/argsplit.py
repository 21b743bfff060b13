"""Command lines that name several runs: ``own flags [FLAG NAME [--] flags...]*``."""

from __future__ import annotations


def split_groups(argv: list[str], flag: str) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """The flags before and between the groups, and each ``flag NAME [--] flags...`` group as
    (NAME, flags); ValueError if ``flag`` comes without a NAME."""
    own, groups, i = [], [], 0
    while i < len(argv):
        if argv[i] != flag:
            own.append(argv[i])
            i += 1
            continue
        if i + 1 >= len(argv):
            raise ValueError(f"{flag} needs a NAME")
        name, j = argv[i + 1], i + 2
        if j < len(argv) and argv[j] == "--":
            j += 1
        k = j
        while k < len(argv) and argv[k] != flag:
            k += 1
        groups.append((name, argv[j:k]))
        i = k
    return own, groups


def split_dashdash(argv: list[str]) -> tuple[list[str], list[str]]:
    """(flags before '--', flags after it); no '--': all are before."""
    if "--" in argv:
        i = argv.index("--")
        return argv[:i], argv[i + 1:]
    return argv, []
