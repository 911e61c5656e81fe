"""The one sub-command dispatcher of ``airpulse COMMAND`` and ``airpulse bench NAME``.

A command table maps a name to ``('module:function', one-line help)``; the module is
imported only when its command runs, so ``--help`` is fast and a broken optional tool
cannot break the others. Every target is a ``main(argv: list[str]) -> int`` function.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable

__all__ = ['Commands', 'Dispatcher']

Commands = dict[str, tuple[str, str]]


def load(target: str) -> Callable[[list[str]], int | None]:
    """The function named by ``'package.module:function'``."""
    module_name, func_name = target.split(':')
    return getattr(importlib.import_module(module_name), func_name)


class Dispatcher:
    """``prog NAME [args...]`` over ``commands``: help, a clear line for an unknown name (exit 2)."""

    def __init__(self, prog: str, commands: Commands, usage_line: str, heading: str, footer: str = '',
                 help_words: tuple[str, ...] = ('-h', '--help', 'help')):
        self.prog = prog
        self.commands = commands
        self.usage_line = usage_line
        self.heading = heading
        self.footer = footer
        self.help_words = help_words

    def usage(self) -> str:
        width = max(len(n) for n in self.commands)
        lines = [self.usage_line, '', self.heading]
        lines += [f'  {n:<{width}}  {h}' for n, (_, h) in self.commands.items()]
        if self.footer:
            lines += ['', self.footer]
        return '\n'.join(lines)

    def known(self, name: str) -> bool:
        if name in self.commands:
            return True
        print(f'{self.prog}: unknown command {name!r}\n\n{self.usage()}', file=sys.stderr)
        return False

    def run(self, name: str, argv: list[str]) -> int:
        """Run command ``name`` (which must be known) with ``argv``; its exit status."""
        return int(load(self.commands[name][0])(argv) or 0)

    def main(self, argv: list[str] | None = None) -> int:
        argv = list(sys.argv[1:] if argv is None else argv)
        if not argv or argv[0] in self.help_words:
            print(self.usage())
            return 0
        if not self.known(argv[0]):
            return 2
        return self.run(argv[0], argv[1:])
