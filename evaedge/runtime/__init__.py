"""onnxruntime-only streaming runtime (issue 5)."""
