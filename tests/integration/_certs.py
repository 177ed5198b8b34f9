"""Throw-away TLS material for the deploy tests: a CA, a router certificate for
localhost/127.0.0.1 and one client certificate per common name.

Uses the ``cryptography`` package when installed, else the ``openssl`` command;
:func:`available` tells whether either exists (the tests skip otherwise).
"""

from __future__ import annotations

import datetime
import importlib.util
import shutil
import subprocess
from pathlib import Path


def available() -> str | None:
    if importlib.util.find_spec("cryptography") is not None:
        return "cryptography"
    if shutil.which("openssl"):
        return "openssl"
    return None


def make_certs(folder: Path, clients=("pwmp-agent", "robot-controller", "scada"),
               backend: str | None = None) -> Path:
    """Write ``ca.pem``, ``router.pem/.key`` and ``<cn>.pem/.key`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    backend = backend or available()
    if backend == "cryptography":
        _with_cryptography(folder, clients)
    elif backend == "openssl":
        _with_openssl(folder, clients)
    else:
        raise RuntimeError("neither cryptography nor openssl is available")
    return folder


def _with_cryptography(folder: Path, clients) -> None:
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(cn):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def builder(subject, issuer, pub):
        return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
                .public_key(pub).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=1)))

    def save(stem, key, cert):
        (folder / f"{stem}.key").write_bytes(key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()))
        (folder / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (builder(name("pwmp-test-ca"), name("pwmp-test-ca"), ca_key.public_key())
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(
              digital_signature=True, key_cert_sign=True, crl_sign=True,
              content_commitment=False, key_encipherment=False, data_encipherment=False,
              key_agreement=False, encipher_only=False, decipher_only=False),
              critical=True)
          .sign(ca_key, hashes.SHA256()))
    (folder / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))

    def leaf(stem, cn, server):
        key = ec.generate_private_key(ec.SECP256R1())
        san = ([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
               if server else [x509.DNSName(cn)])
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        cert = (builder(name(cn), ca.subject, key.public_key())
                .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                               critical=True)
                .add_extension(x509.SubjectAlternativeName(san), critical=False)
                .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        save(stem, key, cert)

    leaf("router", "localhost", True)
    for cn in clients:
        leaf(cn, cn, False)


def _with_openssl(folder: Path, clients) -> None:
    def run(*args):
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
        "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
        "-subj", "/CN=pwmp-test-ca")

    def leaf(stem, cn, ext):
        (folder / f"{stem}.ext").write_text(ext)
        run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
            "-keyout", f"{stem}.key", "-out", f"{stem}.csr", "-subj", f"/CN={cn}")
        run("x509", "-req", "-in", f"{stem}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{stem}.pem", "-days", "1",
            "-extfile", f"{stem}.ext")

    leaf("router", "localhost", "subjectAltName=DNS:localhost,IP:127.0.0.1\n"
         "extendedKeyUsage=serverAuth\nbasicConstraints=critical,CA:FALSE\n")
    for cn in clients:
        leaf(cn, cn, f"subjectAltName=DNS:{cn}\nextendedKeyUsage=clientAuth\n"
             "basicConstraints=critical,CA:FALSE\n")
