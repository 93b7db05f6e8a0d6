"""prinet.deploy."""
