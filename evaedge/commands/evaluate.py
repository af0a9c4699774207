"""`evaedge eval` (issue 2)."""

from ._common import not_done


def evaluate() -> None:
    """Not implemented yet (issue 2)."""
    not_done(2, "eval")
