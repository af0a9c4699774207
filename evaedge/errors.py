"""One exception type for bad input; the CLI turns it into one clear line and a non-zero exit."""


class EvaedgeError(Exception):
    """Bad input or an unmet requirement. The message names the file and says what is wrong."""


class ContractError(EvaedgeError):
    """An ONNX model whose step contract is missing or does not match."""
