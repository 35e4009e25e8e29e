"""Secrets on disk: every file holding a private key or a password is 0600, new or overwritten; role and process
names from flags and role files cannot write outside --out; unwritable --out is one line."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

from deploy import deploy_cli
from deploy.procs import GLH
from deploy.safe_files import write_private

ROLES_DIR = Path(deploy_cli.__file__).with_name("roles")


def mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def _glh(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GLH, *args], capture_output=True, text=True, timeout=60)


def test_certs_keys_are_0600_new_and_overwritten(tmp_path: Path) -> None:
    out = tmp_path / "certs"
    assert deploy_cli.main(["certs", "--out", str(out), "--roles", "hand,wearable"]) == 0
    keys = sorted(out.glob("*.key"))
    assert [k.name for k in keys] == ["ca.key", "hand.key", "wearable.key"]
    assert all(mode(k) == 0o600 for k in keys)
    old = (out / "hand.key").read_bytes()
    os.chmod(out / "hand.key", 0o644)  # an installer copied it with the default umask
    os.chmod(out / "ca.key", 0o644)
    victim = tmp_path / "victim"
    victim.write_text("not a key")
    (out / "wearable.key").unlink()
    (out / "wearable.key").symlink_to(victim)  # a symlink planted where a key goes is replaced, not followed
    assert deploy_cli.main(["certs", "--out", str(out), "--roles", "hand,wearable"]) == 0
    assert (out / "hand.key").read_bytes() != old and mode(out / "hand.key") == 0o600
    assert mode(out / "ca.key") == 0o600  # reused CA key made private
    assert not (out / "wearable.key").is_symlink() and mode(out / "wearable.key") == 0o600
    assert victim.read_text() == "not a key"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left


@pytest.mark.parametrize("roles", ["../escaped", "hand,../../x", "a/b", ".hidden", "x" * 65])
def test_role_names_cannot_leave_out(tmp_path: Path, roles: str) -> None:
    out = tmp_path / "certs"
    r = _glh("deploy", "certs", "--out", str(out), "--roles", roles)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--roles" in r.stderr
    assert not any(p.suffix == ".key" for p in tmp_path.rglob("*"))  # nothing written, inside or outside


def test_unwritable_out_is_one_line() -> None:
    for args in (["certs", "--out", "/proc/nope"], ["users", "--out", "/proc/nope/users.txt"],
                 ["render", "--out", "/proc/nope", "--security", "none"]):
        r = _glh("deploy", *args)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"glh deploy {args[0]}: cannot write /proc/nope") and "--out" in line


def test_usrpwd_render_and_users_files_are_0600(tmp_path: Path) -> None:
    site = tmp_path / "site"
    site.mkdir()
    for toml in ROLES_DIR.glob("*.toml"):
        shutil.copy(toml, site)
    users = site / "users.txt"
    users.write_text("old:secret\n")
    os.chmod(users, 0o644)
    assert deploy_cli.main(["users", "--out", str(users)]) == 0
    assert mode(users) == 0o600 and "old:secret" not in users.read_text()
    (site / "zenoh").mkdir()
    stale = site / "zenoh" / "hand.json5"
    stale.write_text("{}")
    os.chmod(stale, 0o644)
    assert deploy_cli.main(["render", "--out", str(site), "--security", "usrpwd", "--users", str(users)]) == 0
    for conf in (site / "zenoh").glob("*.json5"):
        has_password = '"password"' in conf.read_text()
        assert has_password == (conf.stem != "router"), conf
        assert mode(conf) == (0o600 if has_password else 0o644), conf
    # a tls render holds no password: ordinary files
    assert deploy_cli.main(["render", "--out", str(site), "--security", "tls"]) == 0
    assert '"password"' not in stale.read_text()


def test_process_names_in_role_files_cannot_leave_out(tmp_path: Path) -> None:
    site = tmp_path / "site"
    site.mkdir()
    text = (ROLES_DIR / "hand.toml").read_text()
    (site / "hand.toml").write_text(text.replace('name = "hand"', 'name = "../../../escaped"', 1))
    assert 'name = "../../../escaped"' in (site / "hand.toml").read_text()
    r = _glh("deploy", "render", "--out", str(site), "--security", "none")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "process name" in r.stderr, r.stderr
    assert not list(tmp_path.rglob("*escaped*"))


def test_write_private_replaces_atomically(tmp_path: Path) -> None:
    p = tmp_path / "k"
    p.write_text("old")
    os.chmod(p, 0o644)
    write_private(p, b"new")
    assert p.read_bytes() == b"new" and mode(p) == 0o600
