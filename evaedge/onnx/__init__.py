"""The ONNX step graph's side of the contract: metadata read and written, MAC counting, and the
models embedded in the package."""
