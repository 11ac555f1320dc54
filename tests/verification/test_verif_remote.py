"""Runs by value for Ray tasks (`verification.remote`), without Ray: packing, unpacking,
and requests whose run paths are replaced by the unpacked copies."""

import dataclasses
import hashlib

import pytest

from marl_ribppo.config import ConfigError
from verification.evaluate import make_request, run_request
from verification.remote import (
    CACHE_ENV,
    localised,
    pack_run,
    pack_runs,
    run_packed,
    run_paths,
    unpack_run,
)


def fake_run(root):
    run = root / "my_run"
    (run / "sub").mkdir(parents=True)
    (run / "config.toml").write_text("algo = 'ppo'\n")
    (run / "checkpoint.pt").write_bytes(bytes(range(256)) * 4)
    (run / "sub" / "x.bin").write_bytes(b"\x00\x01")
    (run / ".lock").write_text("1234\n")
    return run


def test_a_packed_run_unpacks_to_the_same_files_and_its_digest_names_its_contents(tmp_path):
    run = fake_run(tmp_path)
    packed = pack_run(run)
    assert packed.name == "my_run"
    assert dict(packed.files) == {
        "checkpoint.pt": (run / "checkpoint.pt").read_bytes(),
        "config.toml": b"algo = 'ppo'\n",
        "sub/x.bin": b"\x00\x01",
    }  # the lock stays behind
    expected = hashlib.sha256()
    for rel, data in sorted(packed.files):
        expected.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
    assert packed.digest == expected.hexdigest()
    where = unpack_run(packed, tmp_path / "node")
    assert where == tmp_path / "node" / packed.digest / "my_run"
    assert sorted(p.relative_to(where).as_posix() for p in where.rglob("*") if p.is_file()) == [
        "checkpoint.pt",
        "config.toml",
        "sub/x.bin",
    ]
    assert (where / "checkpoint.pt").read_bytes() == (run / "checkpoint.pt").read_bytes()
    # Unpacking again finds it; other contents get another directory.
    assert unpack_run(packed, tmp_path / "node") == where
    (run / "config.toml").write_text("algo = 'bppo'\n")
    other = pack_run(run)
    assert other.digest != packed.digest
    assert unpack_run(other, tmp_path / "node") != where
    assert not list((tmp_path / "node" / packed.digest).glob(".unpack-*"))


def test_the_cache_directory_comes_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    packed = pack_run(fake_run(tmp_path))
    assert unpack_run(packed).parent.parent == tmp_path / "cache"


def test_a_missing_run_directory_is_one_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="not a run directory"):
        pack_run(tmp_path / "nowhere")


def test_requests_name_their_ego_and_learned_hdvs_and_are_localised(tmp_path):
    ego = fake_run(tmp_path / "e")
    request = make_request("cut_in", {"gap": 8.0, "speed_diff": -3.0, "trigger_time": 1.0})
    hdv_run = str(tmp_path / "adv")
    scenario = dict(request.scenario)
    scenario["hdv"] = [dict(h) for h in scenario["hdv"]]
    scenario["hdv"][0]["params"] = {"run": hdv_run, "other": 1}
    named = dataclasses.replace(request, scenario=scenario, ego=str(ego))
    assert run_paths(request) == []  # the greedy ego and scripted HDVs: nothing to ship
    assert run_paths(named) == sorted([hdv_run, str(ego)])
    moved = localised(named, {hdv_run: "/node/adv", str(ego): "/node/ego"})
    assert moved.ego == "/node/ego"
    assert moved.scenario["hdv"][0]["params"] == {"run": "/node/adv", "other": 1}
    assert named.scenario["hdv"][0]["params"]["run"] == hdv_run  # the original is unchanged
    with pytest.raises(ConfigError, match="not a run directory"):
        pack_runs(named)  # the adversary directory does not exist


def test_a_packed_request_evaluates_as_the_original(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    request = make_request("cut_in", {"gap": 8.0, "speed_diff": -3.0, "trigger_time": 1.0})
    assert run_packed(request, pack_runs(request)) == run_request(request)


def test_an_address_without_the_ray_backend_is_refused(tmp_path, capsys):
    from marl_ribppo.cli import main

    argv = [
        "falsify",
        "--family",
        "cut_in",
        "--address",
        "127.0.0.1:1",
        "--out",
        str(tmp_path / "y"),
    ]
    assert main(argv) != 0
    assert "--address: only with --backend ray" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
