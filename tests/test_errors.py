"""Damaged inputs give a clear error (the file and what is wrong), a non-zero exit, no
panic, and no partial rig: --out is left as it was and no temporary folder remains."""

import json
import os
import shutil
from pathlib import Path

import pytest

from conftest import run


@pytest.fixture(scope="module")
def scan(binary, tmp_path_factory):
    """A valid scan in template topology (a sampled identity's OBJ)."""
    path = tmp_path_factory.mktemp("scan") / "neutral.obj"
    run(binary, "sample", "--seed", "3", "--out", path)
    return path


def leftovers(parent):
    if not Path(parent).is_dir():
        return []
    return sorted(p.name for p in Path(parent).iterdir() if p.name.startswith(".facerig-"))


def fails(binary, out, *args, expect):
    p = run(binary, "generate", *args, "--out", out, check=False)
    assert p.returncode != 0
    assert "panicked" not in p.stderr and "RUST_BACKTRACE" not in p.stderr, p.stderr
    assert p.stderr.startswith("error: "), p.stderr
    for e in expect:
        assert e in p.stderr, p.stderr
    assert leftovers(Path(out).parent) == []
    return p.stderr


def test_a_valid_scan_works(binary, scan, tmp_path):
    run(binary, "generate", "--scan", scan, "--out", tmp_path / "rig")
    assert sorted(p.name for p in (tmp_path / "rig").iterdir()) == ["report.json", "rig.usdc", "textures"]
    assert leftovers(tmp_path) == []


def test_wrong_vertex_count(binary, tmp_path):
    bad = tmp_path / "triangle.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    fails(binary, tmp_path / "rig", "--scan", bad, expect=[str(bad), "3 vertices", "26719"])
    assert not (tmp_path / "rig").exists()


def test_wrong_faces(binary, scan, tmp_path):
    lines = scan.read_text().splitlines()
    k = next(i for i, l in enumerate(lines) if l.startswith("f "))
    a, b, c, *rest = lines[k].split()[1:]
    lines[k] = "f " + " ".join([b, a, c, *rest])  # flip one face
    bad = tmp_path / "flipped.obj"
    bad.write_text("\n".join(lines) + "\n")
    # With registration off, a scan not in the template's topology is refused by name.
    fails(binary, tmp_path / "rig", "--scan", bad, "--register", "off", expect=[str(bad), "topology", "face 1"])
    assert not (tmp_path / "rig").exists()
    # By default (--register auto) it is registered, and the report says so.
    run(binary, "generate", "--scan", bad, "--out", tmp_path / "registered")
    report = json.loads((tmp_path / "registered" / "report.json").read_text())
    assert "registration" in report["inputs"]["subject"]["scan"], report["inputs"]["subject"]


def test_nan_point(binary, scan, tmp_path):
    lines = scan.read_text().splitlines()
    k = next(i for i, l in enumerate(lines) if l.startswith("v "))
    lines[k] = "v nan 0 0"
    bad = tmp_path / "nan.obj"
    bad.write_text("\n".join(lines) + "\n")
    fails(binary, tmp_path / "rig", "--scan", bad, expect=[str(bad), f"line {k + 1}", "non-finite"])


def test_missing_scan(binary, tmp_path):
    fails(binary, tmp_path / "rig", "--scan", tmp_path / "nope.obj", expect=["nope.obj"])


def test_missing_albedo(binary, tmp_path):
    fails(binary, tmp_path / "rig", "--albedo", tmp_path / "missing.png", expect=["missing.png", "not found"])


def test_damaged_albedo(binary, tmp_path):
    bad = tmp_path / "albedo.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    fails(binary, tmp_path / "rig", "--albedo", bad, expect=[str(bad), "PNG"])


def test_output_under_a_file(binary, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    fails(binary, blocker / "rig", expect=[str(blocker / "rig")])
    assert blocker.read_text() == "not a folder"


def test_read_only_parent(binary, tmp_path):
    launcher = binary
    if os.geteuid() == 0:
        # Root writes into a read-only folder through CAP_DAC_OVERRIDE: CI runs as root, so
        # the binary runs without that capability (util-linux setpriv), as a user would.
        launcher = tmp_path / "facerig-usd-without-dac-override"
        launcher.write_text(f'#!/bin/sh\nexec setpriv --bounding-set=-dac_override -- "{binary}" "$@"\n')
        launcher.chmod(0o755)
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        fails(launcher, parent / "rig", expect=[str(parent / "rig")])
    finally:
        parent.chmod(0o755)


def test_output_where_nothing_can_be_written(binary):
    """Even root cannot create folders under /proc: the error names --out."""
    fails(binary, Path("/proc/self/facerig-rig"), expect=["/proc/self/facerig-rig"])


def test_foreign_folder_is_not_replaced(binary, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    fails(binary, out, expect=[str(out), "--force"])
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_earlier_output_is_replaced(binary, tmp_path, rig_usda):
    # The earlier output: the session's usda rig (conftest), copied rather than made again.
    out = tmp_path / "rig"
    shutil.copytree(rig_usda.parent, out)
    run(binary, "generate", "--out", out)
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "rig.usdc", "textures"]
    assert leftovers(tmp_path) == []


def test_a_failure_keeps_the_earlier_output(binary, tmp_path, rig_grey):
    out = tmp_path / "rig"
    shutil.copytree(rig_grey.parent, out)
    before = (out / "rig.usdc").read_bytes()
    fails(binary, out, "--albedo", tmp_path / "missing.png", expect=["missing.png"])
    assert (out / "rig.usdc").read_bytes() == before


def _files(folder):
    """Every file under `folder` but report.json (which records timings), as bytes."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "report.json"}


def test_a_killed_generate_leaves_the_old_rig_or_the_new_one(binary, tmp_path, rig_usda, rig_grey):
    """`generate` replacing an earlier rig, SIGKILLed (no cleanup of its own can run) at
    moments spread over its run, the last ones close to the swap: --out is the earlier rig
    or the new one, complete, every time; never neither, never a mix. (The swap's own
    steps are killed one by one in rust/core's fsutil tests; this is the real process.)"""
    import signal
    import subprocess
    import time

    from conftest import SUBJECT

    old, new = _files(rig_usda.parent), _files(rig_grey.parent)  # new: what the command below writes
    assert old != new
    command = [str(binary), "generate", *SUBJECT, "--format", "usdc", "--out"]
    start = time.monotonic()
    subprocess.run([*command, str(tmp_path / "whole")], check=True, capture_output=True)
    length = time.monotonic() - start
    assert _files(tmp_path / "whole") == new

    outcomes = []
    for k, fraction in enumerate((0.3, 0.6, 0.85, 0.95, 0.99)):
        out = tmp_path / f"killed{k}"
        shutil.copytree(rig_usda.parent, out)
        p = subprocess.Popen([*command, str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            p.wait(timeout=fraction * length)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGKILL)
            p.wait()
        now = _files(out)
        assert now in (old, new), f"kill at {fraction:.0%} of {length:.1f} s: --out is neither rig ({sorted(now)})"
        if now == new:
            json.loads((out / "report.json").read_text())  # the new rig's report is complete too
        outcomes.append((fraction, p.returncode, "new" if now == new else "old"))
    # At least one kill landed before the swap: else the test killed nothing.
    assert any(r == -signal.SIGKILL and o == "old" for _, r, o in outcomes), outcomes
    # What a SIGKILL leaves (its temporary beside --out) the next run removes: its owner is gone.
    subprocess.run([*command, str(tmp_path / "killed0")], check=True, capture_output=True)
    assert _files(tmp_path / "killed0") == new
    assert leftovers(tmp_path) == []
