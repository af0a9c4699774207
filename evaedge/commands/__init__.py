"""One module per CLI command; each keeps heavy imports (torch) inside its function."""
