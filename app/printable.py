"""The command line's and the apps' `printable`: protocols/printable.py, shared with the record's PDF report."""

from protocols.printable import printable

__all__ = ["printable"]
