"""Subcommands of ``hoeval`` (one module each, discovered automatically)."""
