"""Zenoh over TLS for a lab network: certificates (``dvmc certs``) and access control.

Every process of a run holds a certificate signed by the run's certificate authority (CA),
whose common name (CN) is its identity: ``world``, ``launch``, ``robot-<id>`` (an agent),
``arm-<id>`` (a hardware bridge), ``perception-<n>``. Sessions talk only over ``tls/``
endpoints with mutual TLS (each side verifies the other's certificate against the CA, and the
connecting side the listener's name): a process without a certificate of that CA cannot join.

Access control (Zenoh's ACL, enforced by every session on what it *receives*): the default is
deny; every identity may declare subscriptions and liveliness; what it may **put** is:

==================  ==================================================================
CN                  keys (under ``<key_prefix>/<run_id>/``)
==================  ==================================================================
``robot-<id>``      ``state/robot/<id>``, ``state/slow/<id>``, ``claim``,
                    ``negotiation/bid/<id>``, ``negotiation/release/<id>``, ``arm/target/<id>``,
                    ``runtime/hello/robot/<id>``, ``runtime/ready/<id>``, ``runtime/join/<id>``
``arm-<id>``        ``arm/state/<id>``, ``arm/fault/<id>``, ``gripper/state/<id>``
``perception-<n>``  ``perception/**``
``world``,          everything (the coordinator: clock, arm streams, roster, replay, stop,
``launch``          the simulated humans' claims and hands)
==================  ==================================================================

So an agent publishing as another robot (on ``state/robot/2`` with robot 1's certificate) is
refused by every receiver. With security on, :class:`~dvmc.transport.zenoh_transport.
ZenohTransport` also drops a message whose ``robot_id`` differs from its key's trailing id
(robot 1's certificate on its own key, claiming to be robot 2 inside the payload), and a
``Hello`` whose participant name is not its key's (``runtime/hello/robot/1`` greeting as
``robot/2``).

Certificates: ECDSA P-256, SHA-256, valid ``days`` (default 365); the participants'
certificates carry the given host names and addresses as subject alternative names (the
connecting side verifies the listener's name against them). Private keys are written ``0600``.
Keep ``ca.key`` off the lab machines (it signs new identities).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dvmc.errors import ConfigError, DvmcError

CA_CERT = "ca.pem"
CA_KEY = "ca.key"


def robot_name(robot_id: int) -> str:
    return f"robot-{robot_id}"


def arm_name(robot_id: int) -> str:
    return f"arm-{robot_id}"


@dataclass(frozen=True)
class TlsIdentity:
    """Where one process finds its CA and its own certificate and key (PEM files)."""

    ca: Path
    cert: Path
    key: Path
    name: str

    @classmethod
    def from_dir(cls, directory: str | Path, name: str) -> TlsIdentity:
        """``<dir>/ca.pem``, ``<dir>/<name>.pem``, ``<dir>/<name>.key``; each must exist."""
        d = Path(directory)
        ident = cls(d / CA_CERT, d / f"{name}.pem", d / f"{name}.key", name)
        for field, p in (("ca", ident.ca), ("cert", ident.cert), ("key", ident.key)):
            if not p.is_file():
                raise ConfigError(f"--tls {field}", str(p), "does not exist (make it with "
                                  "`dvmc certs`)")
        return ident


@dataclass(frozen=True)
class Security:
    """TLS identity plus the access-control policy of a run (see the module docstring).

    ``robots``: the robot ids of the run (each gets its rules); ``namespace``: the key
    prefix and run id the rules are written for (``dvmc/*`` matches any run id).
    """

    identity: TlsIdentity
    robots: tuple[int, ...]
    namespace: str = "dvmc/*"
    verify_name: bool = True

    def zenoh_tls(self) -> dict[str, Any]:
        i = self.identity
        return {"root_ca_certificate": str(i.ca), "enable_mtls": True,
                "listen_private_key": str(i.key), "listen_certificate": str(i.cert),
                "connect_private_key": str(i.key), "connect_certificate": str(i.cert),
                "verify_name_on_connect": self.verify_name}

    def access_control(self) -> dict[str, Any]:
        return access_control(self.robots, self.namespace)


def access_control(robots: Iterable[int], namespace: str = "dvmc/*") -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a run of ``robots`` (see the module docstring)."""
    ns = namespace.rstrip("/")
    robots = sorted(set(robots))
    declare = ["declare_subscriber", "declare_queryable", "liveliness_token",
               "declare_liveliness_subscriber", "liveliness_query", "query", "reply"]
    rules: list[dict[str, Any]] = [
        {"id": "declare", "messages": declare, "flows": ["ingress", "egress"],
         "permission": "allow", "key_exprs": ["**"]},
        {"id": "egress", "messages": ["put", "delete"], "flows": ["egress"],
         "permission": "allow", "key_exprs": ["**"]},
        {"id": "all", "messages": ["put", "delete"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{ns}/**"]},
        {"id": "perception", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{ns}/perception/**"]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "coordinator", "cert_common_names": ["world", "launch"]},
        {"id": "perception", "cert_common_names": [f"perception-{n}" for n in range(1, 9)]},
    ]
    everyone = ["coordinator", "perception"]
    policies: list[dict[str, Any]] = [
        {"id": "coordinator", "rules": ["all"], "subjects": ["coordinator"]},
        {"id": "perception", "rules": ["perception"], "subjects": ["perception"]},
    ]
    for r in robots:
        keys = [f"state/robot/{r}", f"state/slow/{r}", "claim", f"negotiation/bid/{r}",
                f"negotiation/release/{r}", f"arm/target/{r}", f"runtime/hello/robot/{r}",
                f"runtime/ready/{r}", f"runtime/join/{r}"]
        rules.append({"id": f"robot{r}", "messages": ["put"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": [f"{ns}/{k}" for k in keys]})
        rules.append({"id": f"arm{r}", "messages": ["put"], "flows": ["ingress"],
                      "permission": "allow",
                      "key_exprs": [f"{ns}/arm/state/{r}", f"{ns}/arm/fault/{r}",
                                    f"{ns}/gripper/state/{r}"]})
        subjects += [{"id": f"robot{r}", "cert_common_names": [robot_name(r)]},
                     {"id": f"arm{r}", "cert_common_names": [arm_name(r)]}]
        everyone += [f"robot{r}", f"arm{r}"]
        policies += [{"id": f"robot{r}", "rules": [f"robot{r}"], "subjects": [f"robot{r}"]},
                     {"id": f"arm{r}", "rules": [f"arm{r}"], "subjects": [f"arm{r}"]}]
    policies.append({"id": "everyone", "rules": ["declare", "egress"], "subjects": everyone})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def insert_security(cfg: Any, security: Security) -> None:
    """Write TLS and access control into a ``zenoh.Config``."""
    cfg.insert_json5("transport/link/tls", json.dumps(security.zenoh_tls()))
    cfg.insert_json5("access_control", json.dumps(security.access_control()))


# ---------------------------------------------------------------------------- certificates
def participant_names(robots: Iterable[int], perception: int = 1) -> list[str]:
    robots = sorted(set(robots))
    return (["world", "launch"] + [robot_name(r) for r in robots] + [arm_name(r) for r in robots]
            + [f"perception-{n}" for n in range(1, perception + 1)])


def make_certificates(out_dir: str | Path, names: Sequence[str], *,
                      hosts: Sequence[str] = ("127.0.0.1", "localhost"), days: int = 365,
                      ca_dir: str | Path | None = None) -> list[Path]:
    """Write a CA (or reuse the one in ``ca_dir``) and one certificate + key per name into
    ``out_dir``; returns the files written. ``hosts``: names and addresses the participants'
    sessions listen on (subject alternative names)."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:  # pragma: no cover - a dependency of the package
        raise DvmcError("certificates need the cryptography package: pip install "
                        "cryptography") from None
    if not names:
        raise ConfigError("names", list(names), "must not be empty")
    if not isinstance(days, int) or days < 1:
        raise ConfigError("--days", days, "must be an integer >= 1")
    sans: list[Any] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if not h or any(c.isspace() for c in h):
                raise ConfigError("--hosts", h, "must be host names or IP addresses") from None
            sans.append(x509.DNSName(h))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    written: list[Path] = []

    def write_key(path: Path, key: Any) -> None:
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
        path.chmod(0o600)
        written.append(path)

    def write_cert(path: Path, cert: Any) -> None:
        path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written.append(path)

    if ca_dir is not None:
        cd = Path(ca_dir)
        try:
            ca_key = serialization.load_pem_private_key((cd / CA_KEY).read_bytes(), None)
            ca_cert = x509.load_pem_x509_certificate((cd / CA_CERT).read_bytes())
        except (OSError, ValueError) as exc:
            raise ConfigError("--ca", str(cd), f"has no usable ca.pem/ca.key ({exc})") from None
        ca_name = ca_cert.subject
        if cd.resolve() != out.resolve():
            write_cert(out / CA_CERT, ca_cert)
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "dvmc run CA")])
        usage = x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                              content_commitment=False, key_encipherment=False,
                              data_encipherment=False, key_agreement=False,
                              encipher_only=False, decipher_only=False)
        ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
                   .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(start).not_valid_after(end)
                   .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                   .add_extension(usage, critical=True)
                   .sign(ca_key, hashes.SHA256()))
        write_key(out / CA_KEY, ca_key)
        write_cert(out / CA_CERT, ca_cert)
    eku = x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                 ExtendedKeyUsageOID.CLIENT_AUTH])
    for name in names:
        if not name or "/" in name or any(c.isspace() for c in name):
            raise ConfigError("name", name, "must be one word like 'robot-1'")
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(eku, critical=False)
                .sign(ca_key, hashes.SHA256()))
        write_key(out / f"{name}.key", key)
        write_cert(out / f"{name}.pem", cert)
    return written
