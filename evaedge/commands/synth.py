"""`evaedge synth` (issue 2)."""

from ._common import not_done


def synth() -> None:
    """Not implemented yet (issue 2)."""
    not_done(2, "synth")
