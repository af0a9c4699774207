"""`evaedge demo` (issue 5)."""

from ._common import not_done


def demo() -> None:
    """Not implemented yet (issue 5)."""
    not_done(5, "demo")
