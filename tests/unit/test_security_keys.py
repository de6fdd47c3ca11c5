"""The key directory: what `keys init` / `keys add` write, file modes, the manifest, rotation."""

from __future__ import annotations

import hashlib
import ipaddress
import json
import shutil
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import NameOID

from swarmform.apps.cli import main as cli
from swarmform.config import SwarmConfig, load_config_text
from swarmform.security import (
    Identity,
    KeyStoreError,
    Role,
    add_member,
    default_identities,
    init_keystore,
    load_keystore,
)
from tests.builders import swarm_toml

SWARM_TOML = swarm_toml("sec", ("uav1", "uav2", "uav3"), shape=None, initial_eta=None)


def swarm() -> SwarmConfig:
    return load_config_text(SWARM_TOML).swarm


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_identity_common_names_round_trip() -> None:
    cases = {
        Identity.agent("uav1"): "agent.uav1",
        Identity(Role.OPERATOR): "operator",
        Identity(Role.MONITOR, "m2"): "monitor.m2",
        Identity("router"): "router",  # type: ignore[arg-type]
    }
    for identity, cn in cases.items():
        assert identity.cn == cn
        assert Identity.from_cn(cn) == identity
    with pytest.raises(ValueError, match="needs the agent's id"):
        Identity(Role.AGENT)
    with pytest.raises(ValueError, match="invalid agent id"):
        Identity.agent("uav/1")
    with pytest.raises(ValueError, match="not a swarmform identity"):
        Identity.from_cn("intruder.uav1")


def test_init_writes_every_member_with_private_modes_and_a_true_manifest(tmp_path: Path) -> None:
    out = tmp_path / "keys"
    store = init_keystore(out, "sec", default_identities(swarm()), hosts={"router": ["zrouter"]})
    assert mode(out) == 0o700
    cns = [m.cn for m in store.members]
    assert cns == [
        "agent.uav1",
        "agent.uav2",
        "agent.uav3",
        "operator",
        "monitor",
        "recorder",
        "launcher",
        "router",
        "replay",
    ]
    ca = cert(out / "ca.pem")
    assert mode(out / "ca.key") == 0o600
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["swarm"] == "sec"
    ca_der = ca.public_bytes(serialization.Encoding.DER)
    assert manifest["ca"]["fingerprint_sha256"] == hashlib.sha256(ca_der).hexdigest()
    passwords = set()
    for member in store.members:
        for private in (member.key, member.signing_key, member.password_file):
            assert mode(out / private) == 0o600, private
        assert mode(out / member.certificate) == 0o644
        c = cert(out / member.certificate)
        c.verify_directly_issued_by(ca)
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == member.cn
        der = c.public_bytes(serialization.Encoding.DER)
        assert member.fingerprint_sha256 == hashlib.sha256(der).hexdigest()
        sans = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert ipaddress.ip_address("127.0.0.1") in sans.get_values_for_type(x509.IPAddress)
        dns = sans.get_values_for_type(x509.DNSName)
        assert ("zrouter" in dns) == (member.cn == "router")
        passwords.add(store.password(member.identity))
        assert store.check_member(member.identity) == member
    assert len(passwords) == len(store.members)  # every member has its own password
    dictionary = (out / "usrpwd.txt").read_text().splitlines()
    assert mode(out / "usrpwd.txt") == 0o600
    assert sorted(dictionary) == sorted(
        f"{m.cn}:{store.password(m.identity)}" for m in store.members
    )
    assert load_keystore(out) == store


def test_add_issues_from_the_same_ca_and_refuses_duplicates(tmp_path: Path) -> None:
    out = tmp_path / "keys"
    before = init_keystore(out, "sec", default_identities(swarm()))
    after = add_member(out, Identity.agent("uav5"), hosts=["uav5.local"])
    assert after.ca_fingerprint_sha256 == before.ca_fingerprint_sha256
    uav5 = after.check_member(Identity.agent("uav5"))
    assert "uav5.local" in uav5.hosts
    assert "agent.uav5:" in (out / "usrpwd.txt").read_text()
    with pytest.raises(KeyStoreError, match="already exists"):
        add_member(out, Identity.agent("uav5"))
    reissued = add_member(out, Identity.agent("uav5"), force=True)
    assert reissued.member(Identity.agent("uav5")).fingerprint_sha256 != uav5.fingerprint_sha256
    with pytest.raises(KeyStoreError, match="keys add"):
        after.member(Identity.agent("uav9"))


def test_rotation_needs_force_makes_a_new_ca_and_old_certificates_fail(tmp_path: Path) -> None:
    out = tmp_path / "keys"
    old = init_keystore(out, "sec", default_identities(swarm()))
    saved = tmp_path / "old"
    shutil.copytree(out, saved)
    with pytest.raises(KeyStoreError, match="--force"):
        init_keystore(out, "sec", default_identities(swarm()))
    fewer = [i for i in default_identities(swarm()) if i.cn != "agent.uav3"]
    new = init_keystore(out, "sec", fewer, force=True)
    assert new.ca_fingerprint_sha256 != old.ca_fingerprint_sha256
    assert not (out / "agent.uav3.pem").exists() and not (out / "agent.uav3.key").exists()
    # An old certificate put back into the rotated directory is not accepted.
    shutil.copy(saved / "agent.uav2.pem", out / "agent.uav2.pem")
    with pytest.raises(KeyStoreError, match="not issued by"):
        new.check_member(Identity.agent("uav2"))


def test_load_reports_missing_and_malformed_manifests(tmp_path: Path) -> None:
    with pytest.raises(KeyStoreError, match="keys init"):
        load_keystore(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(KeyStoreError, match="not valid JSON"):
        load_keystore(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": 1, "swarm": "s"}')
    with pytest.raises(KeyStoreError, match="malformed"):
        load_keystore(tmp_path)


def test_keys_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "swarm.toml"
    config.write_text(SWARM_TOML)
    out = tmp_path / "k"
    assert (
        cli(["keys", "init", "--config", str(config), "--out", str(out), "--san", "router=r"]) == 0
    )
    assert "agent.uav3" in capsys.readouterr().out
    assert "r" in load_keystore(out).member(Identity(Role.ROUTER)).hosts
    assert cli(["keys", "init", "--config", str(config), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli(["keys", "add", "--out", str(out), "--role", "monitor", "--id", "m2"]) == 0
    assert cli(["keys", "list", "--out", str(out)]) == 0
    assert "monitor.m2" in capsys.readouterr().out
    assert cli(["keys", "add", "--out", str(out), "--role", "pilot"]) == 2
    assert cli(["keys", "init", "--config", str(config), "--out", str(out), "--san", "x"]) == 2
