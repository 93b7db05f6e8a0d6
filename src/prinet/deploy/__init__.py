"""prinet.deploy: the edge/server split (wire codec, edge encoder, server regressor, ONNX export); not built yet."""

__all__: list[str] = []
