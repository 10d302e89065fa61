"""Bad input over every command: exit code 2, one line naming the problem, no traceback, and nothing
written or changed (issue 16). Each row is one class of mistake a user makes; the message is the
part of the error that names it."""

import os

import pytest
from typer.testing import CliRunner

from cli.app import app
from conftest import panda_and_sawyer


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A one-episode Panda store, its Sawyer replay and pairs, a directory, a broken YAML, a file."""
    d = panda_and_sawyer(tmp_path_factory.mktemp("bad_input"), ["reach"], 1, 32)
    from demojepa.config import load_config
    from demojepa.train.encoder import train_encoder

    train_encoder(str(d / "panda.zarr"), load_config("tiny", {"encoder.img_size": 32, "pretrain.optim.total": 2, "pretrain.optim.warmup": 1}), d / "enc")
    (d / "adir").mkdir()
    (d / "bad.yaml").write_text("plan: [1, 2\n")
    (d / "afile").write_text("not a directory")
    return d


CASES = [
    # non-positive or absurd counts and sizes
    ("quickstart --episodes 0 -o {d}/out", "--episodes"),
    ("data generate -t reach -n -1 -o {d}/out.zarr", "--episodes"),
    ("data generate -t reach -w -2 -o {d}/out.zarr", "--workers"),
    ("data generate -t reach --size 100000 -o {d}/out.zarr", "--size"),
    ("data generate -t reach -n 1000000000 -o {d}/out.zarr", "seeds must stay below"),
    ("data render {d}/panda.zarr --size 0", "--size"),
    ("data import {d}/afile -f robomimic -o {d}/out.zarr --size 0", "--size"),
    ("data align --src {d}/sawyer.zarr --tgt {d}/panda.zarr -o {d}/out.zarr --steps 0", "--steps"),
    ("data video {d}/panda.zarr -e -1 -o {d}/out", "--episode"),
    ("data video {d}/panda.zarr -e 7 -o {d}/out", "episode must be in 0..0"),
    ("train encoder --store {d}/panda.zarr --out {d}/out --max-steps -1", "--max-steps"),
    ("eval imitate --world-model {d}/adir --pairs {d}/pairs.zarr -o {d}/out -n 0", "--episodes"),
    ("eval world-model --checkpoint {d}/adir --store {d}/panda.zarr --steps 0", "--steps"),
    # configs: a directory, broken YAML, an unknown field blamed on --set (not on the preset file)
    ("train encoder --store {d}/panda.zarr --out {d}/out --config {d}/adir", "neither a preset"),
    ("train encoder --store {d}/panda.zarr --out {d}/out --config {d}/bad.yaml", "not valid YAML"),
    ("train encoder --store {d}/panda.zarr --out {d}/out --set nosuch.field=1", "--set nosuch.field: nosuch"),
    ("data generate -c {d}/adir -o {d}/out.zarr", "no such file"),
    ("data generate -c {d}/bad.yaml -o {d}/out.zarr", "not valid YAML"),
    # the wrong kind of store, filters that select nothing, one path for two roles
    ("data render {d}/pairs.zarr --size 32", "no recorded MuJoCo states"),
    ("data export {d}/pairs.zarr {d}/out.hdf5 -f robomimic", "is a pairs store"),
    ("data export {d}/panda.zarr {d}/out.hdf5 -f nosuch", "unknown format"),
    ("data retarget --src sawyer --store {d}/panda.zarr --out {d}/out.zarr --pairs {d}/out_p.zarr -t stack",
     "no episodes of task(s) ['stack']"),
    ("data retarget --src sawyer --store {d}/panda.zarr --out {d}/panda.zarr --pairs {d}/out_p.zarr",
     "three different paths"),
    ("data render {d}/panda.zarr --size 32 --key state", "rgb_<something>"),
    ("data align-eval --pairs {d}/pairs.zarr -t nosuchtask", "no pairs of task(s) ['nosuchtask']"),
    ("data align-eval --pairs {d}/panda.zarr", "not a pairs store"),
    ("train stage1 --pairs {d}/panda.zarr --encoder {d}/enc --out {d}/out", "not a pairs store"),
    ("train stage2 --pairs {d}/pairs.zarr --stage0 {d}/nope --stage1 {d}/nope --out {d}/out",
     "train one with `djepa train stage0`"),
    ("eval predictor --checkpoint {d}/nope --pairs {d}/pairs.zarr", "train one with `djepa train stage1`"),
    ("eval world-model --checkpoint {d}/nope --store {d}/panda.zarr", "train one with `djepa train stage0`"),
    ("eval views --store {d}/panda.zarr", "exactly one of --checkpoint"),
    ("eval views --store {d}/panda.zarr --pixels -t stack", "no demos of stack"),
    ("eval views --store {d}/pairs.zarr --pixels", "no recorded camera and tool states"),
    ("eval views --store {d}/panda.zarr --pixels --camera {d}/nope.yaml", "nope.yaml' is no such file"),
    ("data render {d}/panda.zarr --camera {d}/bad.yaml", "bad.yaml"),
    # a trained encoder's architecture cannot be overridden (it was silently ignored)
    ("train stage0 --store {d}/panda.zarr --encoder {d}/enc --out {d}/out --set encoder.img_size=32 "
     "--set encoder.depth=2", "--set depth=2 (the encoder has 4)"),
    # missing inputs named as what they are
    ("eval imitate --world-model {d}/nope --pairs {d}/pairs.zarr -o {d}/out", "--world-model"),
    ("train stage0 --store {d}/panda.zarr --encoder {d}/nope --out {d}/out", "train one with `djepa train encoder`"),
    ("data inspect {d}/nope.zarr", "does not exist"),
    # outputs below a regular file
    ("data generate -t reach -n 1 -o {d}/afile/out.zarr", "not writable"),
]


def _tree(d):
    return {os.path.join(r, f): os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(d) for f in fs}


@pytest.mark.parametrize("command, message", CASES, ids=[c for c, _ in CASES])
def test_bad_input_is_one_clear_line_and_writes_nothing(work, command, message):
    before = _tree(work)
    r = CliRunner().invoke(app, command.format(d=work).split())
    assert r.exit_code == 2, r.output
    assert isinstance(r.exception, SystemExit), r.exception           # a handled error, not a traceback
    assert "Traceback" not in r.output
    assert message in " ".join(r.output.split()), r.output
    assert _tree(work) == before, "bad input wrote or changed files"


def test_json_summaries_are_strict_json(capsys):
    """A rerun of a finished training has no loss to report: null, not NaN (invalid JSON)."""
    import json

    from cli.common import emit_json

    emit_json({"final_loss": float("nan"), "rates": [1.0, float("inf")], "n": 3})
    out = capsys.readouterr().out
    assert "NaN" not in out and "Infinity" not in out
    assert json.loads(out) == {"final_loss": None, "rates": [1.0, None], "n": 3}
