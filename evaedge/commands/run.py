"""`evaedge run` (issue 5)."""

from ._common import not_done


def run() -> None:
    """Not implemented yet (issue 5)."""
    not_done(5, "run")
