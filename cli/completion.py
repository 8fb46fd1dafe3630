"""``sct completion SHELL``: the shell script that completes sct's commands and options.

It is argcomplete's (the ``completion`` extra: ``pip install 'sensorimotor[completion]'``):
``eval "$(sct completion bash)"`` in ``~/.bashrc``, the same with zsh; for fish,
``sct completion fish | source``.
"""

from __future__ import annotations

import argparse

from sensorimotor.cli.errors import UsageError

SHELLS = ("bash", "zsh", "fish", "tcsh")


def script(shell: str, program: str = "sct") -> str:
    """The completion script for ``shell``."""
    try:
        import argcomplete
    except ImportError:
        raise UsageError(
            "shell completion needs argcomplete: pip install 'sensorimotor[completion]'"
        ) from None
    return str(argcomplete.shellcode([program], shell=shell))


def run(args: argparse.Namespace) -> int:
    print(script(args.shell), end="")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "completion",
        help="print the shell script that completes sct's commands and options",
        description=(
            "Print the shell completion script for sct (argcomplete's). Bash: "
            'eval "$(sct completion bash)" in ~/.bashrc; zsh the same with zsh; '
            "fish: sct completion fish | source."
        ),
    )
    p.add_argument("shell", choices=SHELLS, help="the shell")
    p.set_defaults(func=run)
