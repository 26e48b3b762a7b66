"""Command-line entry points of the toolkit (thin: parse, call the library, print)."""
