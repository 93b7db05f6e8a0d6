"""prinet.models."""
