"""One exception type for bad input; the CLI turns it into one clear line and a non-zero exit."""

import re

_LINE_BREAKS = re.compile(r"\s*[\r\n]+\s*")


class EvaedgeError(Exception):
    """Bad input or an unmet requirement. The message names the file and says what is wrong, in
    one line: the line breaks of a library's message it quotes (YAML, HDF5) become spaces."""

    def __init__(self, message: object = "", *args):
        super().__init__(_LINE_BREAKS.sub(" ", str(message)).strip(), *args)


class ContractError(EvaedgeError):
    """An ONNX model whose step contract is missing or does not match."""


def install_hint(extra: str) -> str:
    """How to install an optional extra, the one wording every message uses (evaedge installs from
    its clone: README, Install)."""
    return f"pip install '.[{extra}]' in the evaedge clone"
