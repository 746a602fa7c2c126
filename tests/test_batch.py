"""Batch generation (docs/batch.md): a 3-subject manifest with one bad entry gives 2 rigs
and a summary naming the failure through the CLI, through `--shard 1/2` + `--shard 2/2`
+ `--merge`, and through Dask (a LocalCluster of 2 workers, one of them killed
mid-subject), with the same rig bytes every way; a re-run skips finished subjects and
regenerates a changed one; bad manifests are refused naming the line.

Subjects are sampled identities with the fastest blendshape method (what is tested is
the batch, not the methods), so the whole file runs in about a minute."""

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from conftest import run

try:
    import facerig
    import facerig.batch
except ImportError as e:  # a failure, not a skip: scripts/test.sh installs the package
    raise ImportError(f"{e}: build and install it with bash scripts/python-api.sh") from e

FAST = "template"
GOOD = ("a", "b")
BROKEN_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n"


def write_manifest(path, lines):
    path.write_text("".join(json.dumps(l) + "\n" for l in lines))
    return path


@pytest.fixture(scope="module")
def cast(tmp_path_factory):
    """a (seed 1), bad (a broken scan), b (seed 2): the bad one in the middle, so that
    `--shard 1/2` is {a} and `--shard 2/2` is {bad, b}."""
    d = tmp_path_factory.mktemp("cast")
    (d / "broken.obj").write_text(BROKEN_OBJ)
    return write_manifest(
        d / "cast.jsonl",
        [
            {"id": "a", "seed": 1, "blendshapes": FAST},
            {"id": "bad", "scan": "broken.obj", "blendshapes": FAST},
            {"id": "b", "seed": 2, "blendshapes": FAST},
        ],
    )


def rig_bytes(out):
    return {i: (Path(out) / i / "rig.usdc").read_bytes() for i in GOOD}


def check_batch(out, runner):
    """2 rigs, the failure named, nothing partial or temporary left."""
    out = Path(out)
    s = json.loads((out / "summary.json").read_text())
    assert s["runner"] == runner
    status = {r["id"]: r["status"] for r in s["subjects"]}
    assert status == {"a": "ok", "bad": "failed", "b": "ok"}, status
    assert [r["line"] for r in s["subjects"]] == [1, 2, 3]
    (bad,) = [r for r in s["subjects"] if r["id"] == "bad"]
    assert "broken.obj: line 4" in bad["error"], bad["error"]
    for r in s["subjects"]:
        if r["status"] == "ok":
            assert r["rig"] == f"{r['id']}/rig.usdc" and len(r["rig_sha256"]) == 64
            assert r["timings"]["assembly_s"] > 0
    assert (s["ok"], s["skipped"], s["failed"]) == (2, 0, 1)
    csv = (out / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("id,line,status,") and len(csv) == 4
    assert csv[2].startswith("bad,2,failed,") and "broken.obj: line 4" in csv[2]
    assert not (out / "bad").exists()
    assert sorted(p.name for p in out.iterdir()) == ["a", "b", "summary.csv", "summary.json"]
    for i in GOOD:
        files = sorted(p.name for p in (out / i).iterdir())
        assert files == ["batch.json", "report.json", "rig.usdc", "textures"], files
    return s


@pytest.fixture(scope="module")
def cli_batch(binary, cast, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "batch"
    p = run(binary, "batch", cast, "--out", out, check=False)
    assert p.returncode != 0, "a failed subject makes the batch fail"
    assert "1 of 3 subjects failed (bad)" in p.stderr, p.stderr
    assert p.stdout.strip() == str(out / "summary.json")
    return out


def test_cli_batch_gives_two_rigs_and_names_the_failure(cli_batch):
    check_batch(cli_batch, "cli")


def test_batch_rig_is_the_generate_rig(binary, cli_batch, tmp_path):
    """A batch subject is `generate` of the same options, byte for byte."""
    run(binary, "generate", "--seed", "1", "--blendshapes", FAST, "--out", tmp_path / "a")
    assert (tmp_path / "a" / "rig.usdc").read_bytes() == (cli_batch / "a" / "rig.usdc").read_bytes()


def test_shards_and_merge_give_the_same_rigs_and_summary(binary, cast, cli_batch, tmp_path):
    out = tmp_path / "sharded"
    p = run(binary, "batch", cast, "--out", out, "--shard", "1/2", check=False)
    assert p.returncode == 0, p.stderr  # {a}
    assert p.stdout.strip() == str(out / "summary.shard-1-of-2.json")
    p = run(binary, "batch", "--merge", out, check=False)
    assert p.returncode != 0 and "shard(s) 2/2 have no summary yet" in p.stderr, p.stderr
    p = run(binary, "batch", cast, "--out", out, "--shard", "2/2", check=False)
    assert p.returncode != 0, "shard 2 holds the bad subject"
    shard = json.loads((out / "summary.shard-2-of-2.json").read_text())
    assert [r["id"] for r in shard["subjects"]] == ["bad", "b"]
    p = run(binary, "batch", "--merge", out, check=False)
    assert p.returncode != 0 and "1 of 3 subjects failed (bad)" in p.stderr, p.stderr
    for f in out.glob("summary.shard-*.json"):
        f.unlink()
    merged = check_batch(out, "merge")
    assert rig_bytes(out) == rig_bytes(cli_batch)
    cli = json.loads((cli_batch / "summary.json").read_text())
    digests = lambda s: [(r["id"], r["status"], r["rig_sha256"], r["input_digest"]) for r in s["subjects"]]
    assert digests(merged) == digests(cli)


def test_rerun_skips_finished_subjects_and_regenerates_a_changed_one(binary, cast, cli_batch, tmp_path):
    before = {i: (cli_batch / i / "rig.usdc").stat().st_mtime_ns for i in GOOD}
    p = run(binary, "batch", cast, "--out", cli_batch, check=False)
    assert p.returncode != 0  # bad still fails
    s = json.loads((cli_batch / "summary.json").read_text())
    assert {r["id"]: r["status"] for r in s["subjects"]} == {"a": "skipped", "bad": "failed", "b": "skipped"}
    assert {i: (cli_batch / i / "rig.usdc").stat().st_mtime_ns for i in GOOD} == before, "skipped rigs are not rewritten"
    # Python's local runner reads the same records: skipped too.
    s = facerig.batch.run(cast, cli_batch, jobs=2, on_row=lambda r: None)
    assert {r["id"]: r["status"] for r in s["subjects"]} == {"a": "skipped", "bad": "failed", "b": "skipped"}
    # A changed input (b's seed) is regenerated; the moved manifest (another folder,
    # the same scan contents) still matches a's finished rig.
    moved = tmp_path / "moved"
    moved.mkdir()
    (moved / "broken.obj").write_text(BROKEN_OBJ)
    lines = [json.loads(l) for l in cast.read_text().splitlines()]
    lines[2]["seed"] = 3
    p = run(binary, "batch", write_manifest(moved / "cast.jsonl", lines), "--out", cli_batch, check=False)
    s = json.loads((cli_batch / "summary.json").read_text())
    assert {r["id"]: r["status"] for r in s["subjects"]} == {"a": "skipped", "bad": "failed", "b": "ok"}
    assert (cli_batch / "a" / "rig.usdc").stat().st_mtime_ns == before["a"]
    assert (cli_batch / "b" / "rig.usdc").stat().st_mtime_ns != before["b"]
    # Put b back (the other tests compare against seed 2's rig).
    p = run(binary, "batch", cast, "--out", cli_batch, check=False)
    assert {r["id"]: r["status"] for r in json.loads((cli_batch / "summary.json").read_text())["subjects"]}["b"] == "ok"


def test_dask_with_a_worker_killed_mid_subject(cast, cli_batch, tmp_path):
    """Dask, 2 worker processes: one is killed (SIGKILL) while it writes a subject; the
    scheduler reschedules the task, the next output transaction in the folder removes
    the dead worker's temporary (fsutil.clean_stale), and the batch ends with the same
    rigs and summary as the CLI's, nothing partial or temporary left."""
    from distributed import Client, LocalCluster

    out = tmp_path / "dask"
    killed = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, Client(cluster) as client:
        result = {}
        t = threading.Thread(target=lambda: result.update(s=facerig.batch.run(cast, out, client=client, on_row=lambda r: None)))
        t.start()
        deadline = time.monotonic() + 120
        while not killed and time.monotonic() < deadline and t.is_alive():
            # A subject being written: its temporary folder (.facerig-batch-<host>-<pid>-…, fsutil)
            # is there, named by the worker process that writes it; kill that process.
            for tmp in out.glob(".facerig-batch-*") if out.exists() else []:
                pid = int(tmp.name.split("-")[3])  # .facerig-batch-<host>-<pid>-<start>-<n>
                try:
                    workers = {a: p for a, p in client.run(os.getpid).items() if p == pid}
                except Exception:  # a worker between death and restart
                    workers = {}
                if workers:
                    os.kill(pid, signal.SIGKILL)
                    killed.update(pid=pid, temp=tmp.name, worker=next(iter(workers)))
                    break
            time.sleep(0.2)
        t.join(timeout=300)
        assert not t.is_alive(), "the batch did not finish"
    assert killed, "no worker was killed: the test did not test it"
    s = check_batch(out, "dask")
    assert rig_bytes(out) == rig_bytes(cli_batch)
    assert [r["rig_sha256"] for r in s["subjects"]] == [r["rig_sha256"] for r in json.loads((cli_batch / "summary.json").read_text())["subjects"]]


@pytest.mark.parametrize(
    "line, message",
    [
        ('{"id": "a", "seed": 1}\n{"id": "b", "seed": 2,}\n', "cast.jsonl: line 2: not valid JSON"),
        ('{"id": "a", "sead": 1}\n', "cast.jsonl: line 1: unknown key 'sead'"),
        ('{"id": "a", "out": "x"}\n', "line 1: unknown key 'out' (the batch writes each subject to DIR/<id>/)"),
        ('{"id": "a"}\n\n{"id": "a", "seed": 2}\n', "cast.jsonl: line 3: duplicate id 'a' (first on line 1)"),
        ('{"id": "A"}\n{"id": "a"}\n', "line 2: ids 'A' (line 1) and 'a' differ only in case"),
        ('{"id": "../x"}\n', "line 1: id '../x' is not a safe folder name"),
        ('{"id": ".hidden"}\n', "line 1: id '.hidden' is not a safe folder name"),
        ('{"seed": 1}\n', "line 1: no 'id'"),
        ('{"id": "a", "scan": "missing.obj"}\n', "line 1: scan "),
        ('{"id": "a", "blendshapes": "nope"}\n', "line 1: unknown blendshapes method 'nope'"),
        ('{"id": "a", "seed": 1, "scan": "x.obj"}\n', "line 1: --seed and --sigma sample an identity"),
        ('{"id": "a", "units": "mm"}\n', "line 1: --units is an option of a raw scan's registration: it needs --scan"),
        ("", "cast.jsonl: the manifest has no subjects"),
    ],
)
def test_bad_manifests_are_refused_naming_the_line(binary, tmp_path, line, message):
    manifest = tmp_path / "cast.jsonl"
    manifest.write_text(line)
    out = tmp_path / "out"
    p = run(binary, "batch", manifest, "--out", out, check=False)
    assert p.returncode != 0 and p.stderr.startswith("error: ") and message in p.stderr, p.stderr
    assert not out.exists(), "nothing is written for a bad manifest"
    with pytest.raises(facerig.InputError) as e:
        facerig.batch.run(manifest, out)
    assert message in str(e.value)
    if "missing.obj" in line:
        assert f"{tmp_path / 'missing.obj'}: no such file" in p.stderr
