"""Subcommands of ``hoprep`` (one module each, discovered automatically)."""
