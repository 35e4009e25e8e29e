"""A private CA and one certificate per role, for Zenoh TLS / mutual TLS (`glh deploy certs`).

    python -c "from deploy.certs import make_certs; print(make_certs('/tmp/glh-certs'))"

Writes into DIR: `ca.pem` (+ `ca.key`, keep it offline), and per role
`<role>.pem` / `<role>.key`. The certificate's common name is the role name
(that is what the routers' access-control subjects match, `cert_common_names`);
its subject-alternative names are `localhost`, `127.0.0.1` and whatever
`--san ROLE=NAME,IP` adds (the router's certificate must carry the names or
addresses the clients connect to). Keys are EC P-256; certificates last
`days` (default 825). Private keys are written 0600, also over an existing file; a role
name that is not a plain file name (`../x`) is refused before anything is written.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from pathlib import Path

ROLES: tuple[str, ...] = ("router", "wearable", "inference", "hand", "recorder", "operator")


def _name(cn: str):
    from cryptography.x509.oid import NameOID
    from cryptography import x509

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "glh"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    from deploy.safe_files import write_private

    write_private(path, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                          serialization.NoEncryption()))


def _sans(names: list[str]):
    from cryptography import x509

    out: list[x509.GeneralName] = []
    for n in dict.fromkeys(["localhost", "127.0.0.1", *names]):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return x509.SubjectAlternativeName(out)


def make_certs(out: str | Path, roles: tuple[str, ...] | list[str] = ROLES, sans: dict[str, list[str]] | None = None,
               days: int = 825, ca_cn: str = "glh-ca") -> dict[str, Path]:
    """Create (or reuse) the CA in `out` and a certificate per role; return {name: path} of what exists."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from deploy.safe_files import inside

    out = Path(out)
    key_paths = {role: inside(out, role, ".key", "role") for role in roles}  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    ca_key_p, ca_p = out / "ca.key", out / "ca.pem"
    if ca_key_p.exists() and ca_p.exists():  # reuse: new role certs stay valid against the deployed CA
        if ca_key_p.stat().st_mode & 0o077:  # an existing CA key readable by others: make it private
            os.chmod(ca_key_p, 0o600)
        loaded = serialization.load_pem_private_key(ca_key_p.read_bytes(), None)
        if not isinstance(loaded, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{ca_key_p}: not an elliptic-curve key (this CA was not made by glh deploy certs)")
        ca_key = loaded
        ca = x509.load_pem_x509_certificate(ca_p.read_bytes())
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca = (x509.CertificateBuilder().subject_name(_name(ca_cn)).issuer_name(_name(ca_cn))
              .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
              .not_valid_before(now).not_valid_after(now + dt.timedelta(days=3650))
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                           content_commitment=False, key_encipherment=False, data_encipherment=False,
                                           key_agreement=False, encipher_only=False, decipher_only=False),
                             critical=True)
              .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
              .sign(ca_key, hashes.SHA256()))
        _write_key(ca_key_p, ca_key)
        ca_p.write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths = {"ca": ca_p}
    for role in roles:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(_sans((sans or {}).get(role, [])), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_key(key_paths[role], key)
        (out / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        paths[role] = out / f"{role}.pem"
    return paths


def common_name(pem: str | Path) -> str:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    c = x509.load_pem_x509_certificate(Path(pem).read_bytes())
    return str(c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)
