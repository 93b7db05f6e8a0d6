"""CURVE key pairs for ``prinet serve --auth`` / ``prinet edge --auth`` (ZeroMQ's ``zmq.auth`` certificates).

``prinet keys --out DIR`` writes ``server.key`` / ``server.key_secret`` and ``client.key`` /
``client.key_secret``. The server reads its secret certificate and accepts every client whose public
certificate (``*.key``) lies in DIR; an edge reads its secret certificate and the server's public one. On
separate machines the server needs ``server.key_secret`` + the clients' ``*.key``, an edge
``client.key_secret`` + ``server.key``.
"""

from __future__ import annotations

from pathlib import Path

import zmq.auth

SERVER, CLIENT = "server", "client"


def create_keys(out: str | Path) -> dict[str, Path]:
    """Write a server and a client key pair into ``out`` (refusing to overwrite); returns the secret files."""
    out = Path(out)
    existing = [p.name for p in (out / f"{n}.key_secret" for n in (SERVER, CLIENT)) if p.exists()]
    if existing:
        raise ValueError(f"--out {out}: already holds {', '.join(existing)}; use another folder")
    out.mkdir(parents=True, exist_ok=True)
    return {name: Path(zmq.auth.create_certificates(out, name)[1]) for name in (SERVER, CLIENT)}


def _load(path: Path, secret: bool) -> tuple[bytes, bytes | None]:
    if not path.is_file():
        raise ValueError(f"--auth {path.parent}: no {path.name} (make keys with `prinet keys --out DIR`)")
    try:
        public, secret_key = zmq.auth.load_certificate(path)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a CURVE certificate ({exc})") from None
    if secret and secret_key is None:
        raise ValueError(f"{path}: holds no secret key")
    return public, secret_key


def server_keys(auth_dir: str | Path) -> tuple[bytes, bytes]:
    """(public, secret) of the server in ``auth_dir``."""
    return _load(Path(auth_dir) / f"{SERVER}.key_secret", secret=True)  # type: ignore[return-value]


def client_keys(auth_dir: str | Path) -> tuple[bytes, bytes, bytes]:
    """(client public, client secret, server public) from ``auth_dir``."""
    auth_dir = Path(auth_dir)
    public, secret = _load(auth_dir / f"{CLIENT}.key_secret", secret=True)
    server_public, _ = _load(auth_dir / f"{SERVER}.key", secret=False)
    return public, secret, server_public  # type: ignore[return-value]
