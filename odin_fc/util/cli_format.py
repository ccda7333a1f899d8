"""The help layout of the three command lines (``odin-gs``, ``odin-sim``, ``odin-fc``).

Every option shows its default, as argparse's ``ArgumentDefaultsHelpFormatter`` does, except
where the help text already says it (no "(default 5) (default: 5)") and where there is nothing to
show (None, False, an empty list): those help texts say in words what happens without the option.
"""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.HelpFormatter):
    """Options with their defaults."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text.lower() or default is argparse.SUPPRESS:
            return text
        if default is None or default is False or default == [] or default == ():
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{text} (default: %(default)s)"
        return text


def apply_to_tree(parser: argparse.ArgumentParser) -> None:
    """Give ``parser`` and every sub(-sub)command parser this formatter and a description.

    A subcommand without a description gets its one-line help as description, so
    ``odin-gs param list --help`` describes ``list``, not its parent.
    """
    parser.formatter_class = HelpFormatter
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        helps = {a.dest: a.help for a in action._choices_actions}
        for name, child in action.choices.items():
            if child.description is None and helps.get(name):
                child.description = str(helps[name])[:1].upper() + str(helps[name])[1:] + "."
            apply_to_tree(child)
