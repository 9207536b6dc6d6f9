"""``retask fleet certs DIR --robots r1,r2 --consoles c1``: a fleet's CA and one certificate per member.

What the fleet's security rests on (docs/fleet.md, "Security"): Zenoh's own TLS with mutual authentication
(every link between two sessions is a TLS link on which *both* sides show a certificate signed by the
fleet's CA) and Zenoh's own access control, whose subjects are those certificates' common names. This module
only makes the files; ``console.zlink.config`` hands them to Zenoh.

``DIR`` afterwards holds::

    ca.crt               the fleet CA's certificate (every member trusts it, and nothing else)
    ca.key               the CA's private key (0600): keep it off the robots; it is only needed to add members
    <name>.crt / .key    one per robot and console (CN = the name; SAN DNS:localhost, IP:127.0.0.1 and any
                         --host given); keys created 0600
    fleet.json           the roster: {"robots": [...], "consoles": [...]} — which CN has which rights

The roster is not a secret, but it decides who is a console: a session reads it to build its access-control
rules (``zlink.acl``). A name in it without a certificate signed by ``ca.key`` can do nothing.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from console import zlink
from core.errors import RetaskError

ROSTER = "fleet.json"
CA_CERT, CA_KEY = "ca.crt", "ca.key"
VALID_DAYS = 825


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    # Why os.open with 0o600: a key written with the umask's 0644 is readable by every local user until a
    # later chmod; created 0600 it never is
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    os.chmod(path, 0o600)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _member_cert(cn: str, ca_cert: x509.Certificate, ca_key: ec.EllipticCurvePrivateKey,
                 hosts: Sequence[str]) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    now = dt.datetime.now(dt.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        # a member is both a TLS server (its listener) and a client (its connect endpoints)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def _load_ca(d: Path, fleet: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """The CA in ``d``, or a new one (an existing CA is kept: adding a member must not invalidate the rest)."""
    if (d / CA_CERT).exists() and (d / CA_KEY).exists():
        cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
        key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise RetaskError(f"{d / CA_KEY}: not an EC key made by retask fleet certs", kind="bad_request")
        return cert, key
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(f"retask fleet CA {fleet}"))
        .issuer_name(_name(f"retask fleet CA {fleet}"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        .sign(key, hashes.SHA256())
    )
    _write_key(d / CA_KEY, key)
    (d / CA_CERT).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert, key


def make_fleet(d: str | os.PathLike, robots: Sequence[str], consoles: Sequence[str], *,
               hosts: Sequence[str] = (), fleet: str = "retask") -> Path:
    """Write the CA (unless ``d`` has one), one certificate + key per robot and console given, and the
    roster (the members already in ``d``'s roster stay in it, with their certificates)."""
    robots = [zlink.check_name(r, "robot") for r in robots]
    consoles = [zlink.check_name(c, "console") for c in consoles]
    new = (*robots, *consoles)
    if not robots or not consoles:
        raise RetaskError("a fleet needs at least one robot (--robots) and one console (--consoles)",
                          kind="bad_request")
    both = sorted(set(robots) & set(consoles))
    if both or len(set(robots)) != len(robots) or len(set(consoles)) != len(consoles):
        raise RetaskError(f"every name must be unique across robots and consoles (twice: {both or 'a repeat'})",
                          kind="bad_request")
    out = Path(d)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    if (out / ROSTER).exists():  # adding members: the roster keeps the others
        old_r, old_c = roster(out)
        robots = [*old_r, *(r for r in robots if r not in old_r)]
        consoles = [*old_c, *(c for c in consoles if c not in old_c)]
        if set(robots) & set(consoles):
            raise RetaskError(f"{out / ROSTER}: a name cannot be both a robot and a console "
                              f"({', '.join(sorted(set(robots) & set(consoles)))})", kind="bad_request")
    ca_cert, ca_key = _load_ca(out, fleet)
    for cn in new:
        cert, key = _member_cert(cn, ca_cert, ca_key, hosts)
        _write_key(out / f"{cn}.key", key)
        (out / f"{cn}.crt").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (out / ROSTER).write_text(json.dumps({"robots": robots, "consoles": consoles}, indent=1) + "\n")
    return out


CERTS_ENV = "RETASK_FLEET_CERTS"


def certs_dir(given: str | None, fleet: str, env: Mapping[str, str]) -> Path:
    """``--certs DIR``, else ``$RETASK_FLEET_CERTS``, else ``~/.config/retask/fleets/<fleet>``."""
    zlink.check_name(fleet, "fleet")  # before it becomes part of a path
    if given:
        return Path(given)
    if env.get(CERTS_ENV):
        return Path(env[CERTS_ENV])
    return Path(env.get("HOME") or Path.home()) / ".config" / "retask" / "fleets" / fleet


def roster(d: str | os.PathLike) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(robots, consoles)`` of ``d``'s ``fleet.json``; errors name the file."""
    base = Path(d)
    try:
        roster = json.loads((base / ROSTER).read_text())
        robots = tuple(zlink.check_name(r, "robot") for r in roster["robots"])
        consoles = tuple(zlink.check_name(c, "console") for c in roster["consoles"])
    except FileNotFoundError:
        raise RetaskError(f"{base / ROSTER}: missing (make it with: retask fleet certs {d} --robots … "
                          "--consoles …)", kind="bad_request") from None
    except (ValueError, KeyError, TypeError) as e:
        raise RetaskError(f"{base / ROSTER}: not a roster ({e})", kind="bad_request") from None
    return robots, consoles


def load(d: str | os.PathLike, name: str, fleet: str, role: str = "robot") -> zlink.Security:
    """``name``'s credentials in ``fleet`` as a ``role`` ("robot" or "console"), from a directory made by
    ``make_fleet``; errors name the file."""
    base = Path(d)
    robots, consoles = roster(base)
    if name not in (robots if role == "robot" else consoles):
        raise RetaskError(f"{name!r} is not a {role} of {base / ROSTER} "
                          f"(robots {', '.join(robots)}; consoles {', '.join(consoles)})", kind="bad_request")
    files = [base / CA_CERT, base / f"{name}.crt", base / f"{name}.key"]
    for f in files:
        if not f.is_file():
            raise RetaskError(f"{f}: missing", kind="bad_request")
    return zlink.Security(fleet, name, str(files[0]), str(files[1]), str(files[2]), robots, consoles)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="retask fleet certs",
                                description="make a fleet CA and one certificate + key per robot and console")
    p.add_argument("dir", help="output directory (created 0700; an existing CA in it is reused)")
    p.add_argument("--robots", required=True, help="comma-separated robot names (the [[robot]] names)")
    p.add_argument("--consoles", required=True, help="comma-separated console names (e.g. c1)")
    p.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                   help="also valid for this DNS name or IP (besides localhost and 127.0.0.1)")
    p.add_argument("--fleet", default="retask", help="a label for the CA's name")
    args = p.parse_args(argv)
    split = lambda s: [x.strip() for x in s.split(",") if x.strip()]  # noqa: E731
    try:
        out = make_fleet(args.dir, split(args.robots), split(args.consoles), hosts=args.host, fleet=args.fleet)
    except (RetaskError, OSError, ValueError) as e:
        print(f"retask fleet certs: {e}", file=sys.stderr)
        return 2
    print(f"retask fleet certs: {out}: CA, {args.robots} (robots), {args.consoles} (consoles); keep "
          f"{out / CA_KEY} off the robots", flush=True)
    return 0
