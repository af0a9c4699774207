"""One module per CLI command. cli.py imports them all at start-up (for --help), so each keeps
its heavy imports (numpy, onnxruntime, torch, rich) inside its command function."""
