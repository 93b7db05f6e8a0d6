"""prinet.deploy: the edge/server split of section II (docs/deployment.md, docs/wire-format.md).

``codec`` (wire format v1) · ``engine`` (edge and server parts on PyTorch or ONNX Runtime) · ``pipeline`` (a
dataset folder -> latents, with the cache's preprocessing) · ``server`` (ZeroMQ ROUTER) · ``client`` (DEALER
with resend) · ``edge`` (``prinet edge`` / ``prinet predict`` runs) · ``export`` (ONNX) · ``keys`` (CURVE).
"""

__all__: list[str] = []
