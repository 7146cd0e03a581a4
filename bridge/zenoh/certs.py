"""A private CA and its certificates, made with ``openssl`` (the steps docs/telemetry.md shows
by hand, "Two machines"), for tests and benchmarks.

Keys are EC P-256, certificates are valid for ``days`` with ``subjectAltName`` naming where
the holder is reached (``IP:127.0.0.1`` by default) and both server and client use, so one
certificate serves a session's listeners and its outgoing links.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

_NEW_KEY = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise RuntimeError("openssl is not installed")
    proc = subprocess.run([exe, *args], capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {proc.stderr.strip()}")


def make_ca(directory: Path, name: str = "quadsil-ca", days: int = 30) -> tuple[Path, Path]:
    """``(NAME.pem, NAME.key)``: a self-signed CA certificate and its key in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    pem, key = directory / f"{name}.pem", directory / f"{name}.key"
    _openssl("req", "-x509", *_NEW_KEY, "-days", str(days), "-subj", f"/CN={name}",
             "-keyout", str(key), "-out", str(pem),
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")  # fmt: skip
    return pem, key


def make_cert(
    directory: Path,
    ca: tuple[Path, Path],
    name: str,
    alt_names: Sequence[str] = ("IP:127.0.0.1",),
    days: int = 30,
) -> tuple[Path, Path]:
    """``(NAME.pem, NAME.key)``: a certificate with common name ``name`` signed by ``ca``."""
    directory.mkdir(parents=True, exist_ok=True)
    pem, key = directory / f"{name}.pem", directory / f"{name}.key"
    csr, ext = directory / f"{name}.csr", directory / f"{name}.ext"
    _openssl("req", *_NEW_KEY, "-subj", f"/CN={name}", "-keyout", str(key), "-out", str(csr))
    ext.write_text(
        f"subjectAltName={','.join(alt_names)}\n"
        "extendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n"
    )
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]),
             "-CAcreateserial", "-days", str(days), "-out", str(pem),
             "-extfile", str(ext))  # fmt: skip
    csr.unlink()
    ext.unlink()
    return pem, key


def write_security_file(
    path: Path, ca: Path, cert: tuple[Path, Path], extra: str = ""
) -> Path:
    """A security file (security.py) with ``[tls]`` naming these files, and ``extra`` TOML."""
    path.write_text(
        f'[tls]\nca = "{ca}"\ncert = "{cert[0]}"\nkey = "{cert[1]}"\n' + extra, encoding="utf-8"
    )
    return path
