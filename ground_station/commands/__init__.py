"""Subcommands of ``odin-gs``: each module defines ``register(subparsers)`` and sets ``func``."""
