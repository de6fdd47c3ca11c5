"""The swarm's key directory: a certificate authority, one identity per member, a manifest.

Layout written by ``init_keystore`` (``swarmform keys init``) and ``add_member``
(``swarmform keys add``); ``<cn>`` is ``Identity.cn`` (``agent.uav1``, ``operator``, ...)::

    DIR/                      0700
      manifest.json           who is who: role, id, CN, file names, fingerprints (public)
      ca.pem                  the swarm CA certificate (public; every process trusts it)
      ca.key                  the CA private key: needed only by `keys add`; keep it offline
      <cn>.pem                the member's X.509 certificate, CN = <cn>, signed by the CA
      <cn>.key                its private key (TLS, mode mtls)
      <cn>.sign.key           its Ed25519 key for optional end-to-end payload signatures
      <cn>.password           its password (mode usrpwd)
      usrpwd.txt              every member's "<cn>:<password>": the router's dictionary
    private files 0600, public files 0644.

Why one CA per swarm and per ``keys init``: Zenoh accepts any certificate the configured
root CA signed, so re-running ``keys init`` (rotation) makes a new CA and every certificate
of the old set is refused at the TLS handshake. ECDSA P-256 keys: what rustls (Zenoh's TLS)
supports everywhere, with cheap handshakes. Member certificates carry localhost, 127.0.0.1 and
::1 as subject alternative names plus any extra host names given per CN, because Zenoh checks
the dialled host against the certificate (``verify_name_on_connect``).
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import json
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, ed25519
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarmform.config.models import SwarmConfig
from swarmform.security.identity import SERVICE_ROLES, Identity, Role

MANIFEST = "manifest.json"
CA_CERT = "ca.pem"
CA_KEY = "ca.key"
DICTIONARY = "usrpwd.txt"
FORMAT = 1
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")
CA_DAYS = 3650
MEMBER_DAYS = 365


class KeyStoreError(ValueError):
    """A key directory that cannot be used; the message names the file and what to do."""


@dataclass(frozen=True)
class Member:
    """One manifest entry (file names are relative to the key directory)."""

    role: str
    id: str | None
    cn: str
    certificate: str
    key: str
    signing_key: str
    password_file: str
    fingerprint_sha256: str
    signing_public_key: str
    not_after_utc: str
    hosts: tuple[str, ...]

    @property
    def identity(self) -> Identity:
        return Identity(Role(self.role), self.id)


@dataclass(frozen=True)
class KeyStore:
    """A loaded key directory (``load_keystore``); paths are absolute."""

    path: Path
    swarm: str
    ca_fingerprint_sha256: str
    members: tuple[Member, ...]

    @property
    def ca_certificate(self) -> Path:
        return self.path / CA_CERT

    @property
    def dictionary(self) -> Path:
        return self.path / DICTIONARY

    def member(self, identity: Identity) -> Member:
        for member in self.members:
            if member.cn == identity.cn:
                return member
        raise KeyStoreError(
            f"{self.path / MANIFEST}: no identity {identity.cn!r} "
            f"(add it: swarmform keys add --out {self.path} --role {identity.role}"
            + (f" --id {identity.id})" if identity.id else ")")
        )

    def file(self, name: str) -> Path:
        return self.path / name

    def password(self, identity: Identity) -> str:
        path = self.file(self.member(identity).password_file)
        try:
            return path.read_text(encoding="utf-8").strip()
        except OSError as error:
            raise KeyStoreError(f"{path}: cannot read: {error.strerror}") from None

    def check_member(self, identity: Identity, mode: str | None = None) -> Member:
        """The member's entry after checking its certificate exists, names it and was issued
        by this directory's CA, and that the files ``mode`` needs (``member_files``; every
        file when None) are there: a clear error here instead of Zenoh's connect timeout.
        A container holding only its own mode's files (``swarmform compose``) passes."""
        member = self.member(identity)
        cert = _read_cert(self.file(member.certificate))
        ca = _read_cert(self.ca_certificate)
        try:
            cert.verify_directly_issued_by(ca)
        except (ValueError, TypeError, InvalidSignature) as error:
            raise KeyStoreError(
                f"{self.file(member.certificate)} was not issued by {self.ca_certificate} "
                f"({type(error).__name__}); the key directory was rotated or mixed: "
                "re-issue it with `swarmform keys add --force`"
            ) from None
        if _common_name(cert) != identity.cn:
            raise KeyStoreError(
                f"{self.file(member.certificate)} names {_common_name(cert)!r}, not {identity.cn!r}"
            )
        needed = (
            (member.key, member.password_file, member.signing_key)
            if mode is None
            else member_files(identity, mode)
        )
        for name in needed:
            if not self.file(name).is_file():
                raise KeyStoreError(f"{self.file(name)}: missing (listed in {MANIFEST})")
        return member


def member_files(identity: Identity, mode: str) -> tuple[str, ...]:
    """The files of ``identity`` a process in ``mode`` opens (its certificate and TLS key, or
    its password; a router in mode usrpwd also the dictionary), named as ``keys init``
    names them. ``ca.pem`` and ``manifest.json`` are needed besides, by everyone."""
    cn = identity.cn
    if mode == "mtls":
        return (f"{cn}.pem", f"{cn}.key")
    if mode == "usrpwd":
        extra = (DICTIONARY,) if identity.role is Role.ROUTER else ()
        return (f"{cn}.pem", f"{cn}.password", *extra)
    return ()


def share_with_uid(
    store: KeyStore, identities: Iterable[Identity], mode: str, uid: int
) -> list[Path]:
    """Make the private files ``mode`` needs of ``identities`` (``member_files``) readable by
    ``uid`` (a container's user, who cannot read a bind-mounted 0600 file of another owner);
    returns them.

    As root: each file is given to ``uid`` (owner and group) and stays 0600. Otherwise
    (chown is root's): the files become 0644 and the directory stays 0700, so on the host
    only their owner can reach them, and inside a container only the files it mounts exist.
    """
    private = {
        store.file(name)
        for identity in identities
        for name in member_files(identity, mode)
        if not name.endswith(".pem")
    }
    os.chmod(store.path, 0o700)
    as_root = os.geteuid() == 0
    for path in sorted(private):
        if as_root:
            os.chown(path, uid, uid)
            os.chmod(path, 0o600)
        else:
            os.chmod(path, 0o644)
    return sorted(private)


def default_identities(swarm: SwarmConfig) -> list[Identity]:
    """Everyone a swarm needs: each agent by id, then one of each service role."""
    return [Identity.agent(i) for i in swarm.agent_ids] + [Identity(r) for r in SERVICE_ROLES]


# ------------------------------------------------------------------------------ files


def _write(path: Path, data: bytes, mode: int) -> None:
    """Create or replace ``path`` with exactly ``mode`` (never briefly world-readable)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)
        os.write(fd, data)
    finally:
        os.close(fd)


def _private(path: Path, data: bytes) -> None:
    _write(path, data, 0o600)


def _public(path: Path, data: bytes) -> None:
    _write(path, data, 0o644)


def _read_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except OSError as error:
        raise KeyStoreError(f"{path}: cannot read: {error.strerror}") from None
    except ValueError:
        raise KeyStoreError(f"{path}: not a PEM certificate") from None


def _common_name(cert: x509.Certificate) -> str:
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    value = names[0].value if names else ""
    return value if isinstance(value, str) else value.decode()


def _fingerprint(cert: x509.Certificate) -> str:
    return hashlib.sha256(cert.public_bytes(serialization.Encoding.DER)).hexdigest()


def _pem_key(key: ec.EllipticCurvePrivateKey | ed25519.Ed25519PrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


# ------------------------------------------------------------------------------ issuing


def _make_ca(swarm: str, days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(f"swarmform {swarm} CA {secrets.token_hex(4)}")
    cert = (
        _builder(name, name, key, _now() + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarmform"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _builder(
    subject: x509.Name,
    issuer: x509.Name,
    key: ec.EllipticCurvePrivateKey,
    not_after: datetime.datetime,
) -> x509.CertificateBuilder:
    """A certificate of `key`'s public key, valid from five minutes ago (clock skew between
    the machines of one swarm) until `not_after`."""
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(_now() - datetime.timedelta(minutes=5))
        .not_valid_after(not_after)
    )


def _key_usage(ca: bool) -> x509.KeyUsage:
    """Signatures only; a CA also signs certificates and CRLs."""
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _issue(
    ca_key: ec.EllipticCurvePrivateKey,
    ca_cert: x509.Certificate,
    cn: str,
    hosts: Sequence[str],
    days: int,
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    not_after = min(_now() + datetime.timedelta(days=days), ca_cert.not_valid_after_utc)
    cert = (
        _builder(_name(cn), ca_cert.subject, key, not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName([_san(h) for h in hosts]), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def _write_member(
    out: Path,
    ca_key: ec.EllipticCurvePrivateKey,
    ca_cert: x509.Certificate,
    identity: Identity,
    extra_hosts: Iterable[str],
    days: int,
) -> Member:
    cn = identity.cn
    hosts = tuple(dict.fromkeys([*DEFAULT_HOSTS, *extra_hosts]))
    key, cert = _issue(ca_key, ca_cert, cn, hosts, days)
    signing = ed25519.Ed25519PrivateKey.generate()
    member = Member(
        role=identity.role.value,
        id=identity.id,
        cn=cn,
        certificate=f"{cn}.pem",
        key=f"{cn}.key",
        signing_key=f"{cn}.sign.key",
        password_file=f"{cn}.password",
        fingerprint_sha256=_fingerprint(cert),
        signing_public_key=signing.public_key()
        .public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        .hex(),
        not_after_utc=cert.not_valid_after_utc.isoformat(),
        hosts=hosts,
    )
    _private(out / member.key, _pem_key(key))
    _private(out / member.signing_key, _pem_key(signing))
    # token_urlsafe: [A-Za-z0-9_-] only, so never a ':' that would break the dictionary.
    _private(out / member.password_file, (secrets.token_urlsafe(24) + "\n").encode())
    _public(out / member.certificate, cert.public_bytes(serialization.Encoding.PEM))
    return member


def _write_manifest(out: Path, swarm: str, ca_fingerprint: str, members: Sequence[Member]) -> None:
    doc: dict[str, Any] = {
        "format": FORMAT,
        "swarm": swarm,
        "ca": {"certificate": CA_CERT, "key": CA_KEY, "fingerprint_sha256": ca_fingerprint},
        "usrpwd_dictionary": DICTIONARY,
        "members": [asdict(m) for m in members],
    }
    lines = []
    for m in members:
        password = (out / m.password_file).read_text(encoding="utf-8").strip()
        lines.append(f"{m.cn}:{password}\n")
    _private(out / DICTIONARY, "".join(lines).encode())
    _public(out / MANIFEST, (json.dumps(doc, indent=2) + "\n").encode())


def _prepare_dir(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(out, 0o700)


def init_keystore(
    out: str | Path,
    swarm: str,
    identities: Sequence[Identity],
    *,
    hosts: Mapping[str, Sequence[str]] | None = None,
    days: int = MEMBER_DAYS,
    ca_days: int = CA_DAYS,
    force: bool = False,
) -> KeyStore:
    """A new CA and one identity per entry of ``identities`` in ``out``.

    An existing key directory is replaced only with ``force`` (rotation): the new CA refuses
    every certificate of the old one, and the old files are deleted. ``hosts`` maps a CN to
    extra subject alternative names (e.g. ``{"router": ["router"]}`` in a compose network).
    """
    out = Path(out)
    if days < 1 or ca_days < 1:
        raise KeyStoreError("certificate lifetimes must be at least one day")
    cns = [i.cn for i in identities]
    duplicates = sorted({cn for cn in cns if cns.count(cn) > 1})
    if duplicates:
        raise KeyStoreError(f"identities given twice: {duplicates}")
    old: KeyStore | None = None
    if (out / MANIFEST).exists():
        if not force:
            raise KeyStoreError(
                f"{out} already holds a key set; rotating it replaces every key and "
                "certificate (the old ones stop working): pass --force to do that"
            )
        old = load_keystore(out)
    _prepare_dir(out)
    ca_key, ca_cert = _make_ca(swarm, ca_days)
    _private(out / CA_KEY, _pem_key(ca_key))
    _public(out / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM))
    extra = hosts or {}
    members = [
        _write_member(out, ca_key, ca_cert, i, extra.get(i.cn, ()), days) for i in identities
    ]
    _write_manifest(out, swarm, _fingerprint(ca_cert), members)
    if old is not None:
        keep = {name for m in members for name in _files(m)}
        for stale in (name for m in old.members for name in _files(m)):
            if stale not in keep:
                (out / stale).unlink(missing_ok=True)
    return load_keystore(out)


def add_member(
    out: str | Path,
    identity: Identity,
    *,
    hosts: Sequence[str] = (),
    days: int = MEMBER_DAYS,
    force: bool = False,
) -> KeyStore:
    """Issue one more identity from the directory's CA (``force``: re-issue an existing one,
    which invalidates nothing else; its old certificate stays valid until it expires)."""
    store = load_keystore(out)
    exists = any(m.cn == identity.cn for m in store.members)
    if exists and not force:
        raise KeyStoreError(
            f"{store.path}: {identity.cn!r} already exists (pass --force to re-issue it)"
        )
    try:
        ca_key = serialization.load_pem_private_key((store.path / CA_KEY).read_bytes(), None)
    except OSError as error:
        raise KeyStoreError(
            f"{store.path / CA_KEY}: cannot read the CA key ({error.strerror}); `keys add` needs it"
        ) from None
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise KeyStoreError(f"{store.path / CA_KEY}: not an EC private key")
    ca_cert = _read_cert(store.ca_certificate)
    member = _write_member(store.path, ca_key, ca_cert, identity, hosts, days)
    members = [m for m in store.members if m.cn != identity.cn] + [member]
    _write_manifest(store.path, store.swarm, store.ca_fingerprint_sha256, members)
    return load_keystore(store.path)


def _files(member: Member) -> tuple[str, ...]:
    return (member.certificate, member.key, member.signing_key, member.password_file)


def load_keystore(path: str | Path) -> KeyStore:
    """Read ``manifest.json``; KeyStoreError (naming the file) if it is missing or malformed."""
    root = Path(path).resolve()
    file = root / MANIFEST
    try:
        doc = json.loads(file.read_text(encoding="utf-8"))
    except OSError as error:
        raise KeyStoreError(
            f"{file}: cannot read ({error.strerror}); create the keys with "
            "`swarmform keys init --config SWARM.toml --out DIR`"
        ) from None
    except json.JSONDecodeError as error:
        raise KeyStoreError(f"{file}: not valid JSON: {error}") from None
    try:
        if doc["format"] != FORMAT:
            raise KeyStoreError(f"{file}: format {doc['format']!r}, this build reads {FORMAT}")
        members = tuple(Member(**{**m, "hosts": tuple(m["hosts"])}) for m in doc["members"])
        store = KeyStore(
            path=root,
            swarm=str(doc["swarm"]),
            ca_fingerprint_sha256=str(doc["ca"]["fingerprint_sha256"]),
            members=members,
        )
    except (KeyError, TypeError) as error:
        raise KeyStoreError(f"{file}: malformed manifest ({error!r})") from None
    for member in members:
        Identity.from_cn(member.cn)  # every CN must name a swarmform identity
    return store
