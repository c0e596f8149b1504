"""The bad-input corpus (issue #11, part 1): every input problem ends in exit status 2 and one line on
stderr that names the file or config key and the field, within 10 s, with no traceback and nothing written.

Cases run in-process through :func:`cirl_rl.app.experiment.run_cli` with the recipe's own ``main`` and pre-check
(as ``python recipes/<recipe>.py ...`` does); a few run as real subprocesses to prove the end-to-end exit
status and that config and world errors answer before torch is imported.
"""

import copy
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "recipes"))

#: a 4 x 3 world (tests/conftest.py's TINY): runs in a fraction of a second if a case gets through
WORLD = {
    "gamma": 0.8, "noise": 0.05, "gridsize": 1, "dimensions": [3, 2], "offset": [1.5, 1.0],
    "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "b_values": {"default": 0.02}, "b_units": "occupancy",
    "exits": [[[3, 2], [3, 2]]],
    "obstacles": {"c": [[[1, 1], [2, 1]]]},
}
#: keeps a case that is wrongly accepted short (it then fails on the exit status, not on time)
FAST = ["runs=1", "max_iter=2", "expert.n_trajectories=20", "expert.horizon=20", "expert.cloned_transitions=2000",
        "hooks.progress=false", "hooks.tensorboard=false", "output.figures=false", "hooks.eval_every=1",
        "hooks.log_every=1"]
LEAD = pytest.mark.xfail(reason="config schema (lead)", strict=False)


def _has_schema() -> bool:
    import importlib.util

    return importlib.util.find_spec("cirl_rl.core.schema") is not None
BINARY = b"PK\x03\x04\x00\x00binary"
LATIN1 = json.dumps(WORLD).encode() + b" \xe9\xff"
BLANK = b"  \n "
BAD_JSON = b'{"gridsize": 1,'
DUPLICATE = json.dumps(WORLD)[:-1].encode() + b', "noise": 0.2}'
DEEP = b'{"exits": ' + b"[" * 100000 + b"]" * 100000 + b"}"
PICKLE_GARBAGE = b"\x80\x02garbage"


class NotTensors:
    """A pickled object that ``weights_only`` loading refuses."""

    def __init__(self):
        self.x = 1


def _world(tmp: Path, name: str = "w.json", **change) -> Path:
    d = copy.deepcopy(WORLD)
    for k, v in change.items():
        if v is _DROP:
            d.pop(k, None)
        else:
            d[k] = v
    p = tmp / name
    p.write_text(json.dumps(d))
    return p


_DROP = object()


def _bytes(tmp: Path, data: bytes, name: str = "f") -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def _pt(tmp: Path, obj, name: str = "x.pt") -> Path:
    p = tmp / name
    torch.save(obj, p)
    return p


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Real files to corrupt: demonstrations of WORLD and a 2-iteration checkpoint trained on it."""
    from sgda_cirl import main

    from cirl_rl.app.experiment import sample_demonstrations
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.constrained import dual_ascent_expert
    from cirl_rl.model.demos import save_demonstrations
    from cirl_rl.model.world import world_from_dict

    tmp = tmp_path_factory.mktemp("made")
    world = world_from_dict(WORLD, source="WORLD")
    cmdp = TabularCMDP.from_world(world)
    td = sample_demonstrations(cmdp, dual_ascent_expert(cmdp, 0.1).pi, 20, 20, seed=0)
    save_demonstrations(tmp / "demos.pt", td, world)
    wfile = _world(tmp)
    main([f"world={wfile}", f"output.dir={tmp / 'run'}", *FAST])
    return {"demos": tmp / "demos.pt", "checkpoint": tmp / "run" / "checkpoint.pt", "td": td, "world": world}


def _demos_payload(made, **change):
    data = torch.load(made["demos"], weights_only=True)
    for k, v in change.items():
        data[k] = v
    return data


def _run(recipe: str, argv: list[str], capfd) -> tuple[int, str, float]:
    """``python recipes/<recipe>.py *argv`` in-process: (exit status, stderr, seconds)."""
    from cirl_rl.app.experiment import check_training_inputs, run_cli

    if recipe == "make_expert":
        from make_expert import main
        check = None
    else:
        from sgda_cirl import main as sgda_main

        def main(a):
            return sgda_main(a, default_config=recipe)

        def check(a):
            return check_training_inputs(a, recipe)
    capfd.readouterr()
    t0 = time.perf_counter()
    try:
        run_cli(main, argv, check=check)
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capfd.readouterr().err, time.perf_counter() - t0


# ------------------------------------------------------------------------------------------- the corpus
# each case: (id, recipe, argv builder (tmp, made) -> argv, regex the error line must match)
W = "world"


def wcase(cid, pattern, **change):
    """A world file with ``change`` applied: the line must name the world file and the field."""
    return (cid, "sgda_cirl", lambda t, m: [f"world={_world(t, **change)}"], r"w\.json: field '" + pattern)


CASES = [
    # --- files that are not what they claim: the world
    ("world-directory", "sgda_cirl", lambda t, m: [f"world={t}"], r"config key 'world': .* is a directory"),
    ("world-binary", "sgda_cirl", lambda t, m: [f"world={_bytes(t, BINARY)}"],
     r"config key 'world': .*binary file"),
    ("world-not-utf8", "sgda_cirl", lambda t, m: [f"world={_bytes(t, LATIN1)}"],
     r"not UTF-8 text"),
    ("world-empty", "sgda_cirl", lambda t, m: [f"world={_bytes(t, b'')}"], r"config key 'world': .* is empty"),
    ("world-whitespace", "sgda_cirl", lambda t, m: [f"world={_bytes(t, BLANK)}"], r"is empty"),
    ("world-bad-json", "sgda_cirl", lambda t, m: [f"world={_bytes(t, BAD_JSON)}"],
     r"not valid JSON .*line 1"),
    ("world-missing", "sgda_cirl", lambda t, m: [f"world={t / 'nope.json'}"], r"no such world file"),
    ("world-device", "sgda_cirl", lambda t, m: ["world=/dev/null"], r"/dev/null: is not a regular file"),
    ("world-array", "sgda_cirl", lambda t, m: [f"world={_bytes(t, b'[1, 2]')}"], r"expected a JSON object"),
    ("world-duplicate-key", "sgda_cirl",
     lambda t, m: [f"world={_bytes(t, DUPLICATE)}"],
     r"field 'noise' appears twice"),
    ("world-5000-digit-number", "sgda_cirl",
     lambda t, m: [f"world={_bytes(t, json.dumps(WORLD).replace('0.05', '1' + '0' * 5000).encode())}"],
     r"cannot be read as a world file"),
    ("world-deep-nesting", "sgda_cirl",
     lambda t, m: [f"world={_bytes(t, DEEP)}"],
     r"cannot be read as a world file"),
    ("world-key-empty", "sgda_cirl", lambda t, m: ["world="], r"config key 'world'"),
    # --- numbers: every world field, finite and in range, named as the user wrote it
    wcase("noise-nan", "noise'.*finite", noise=float("nan")),
    wcase("noise-negative", "noise'.*>= 0", noise=-0.1),
    wcase("noise-one", "noise'.*< 1", noise=1),
    wcase("noise-string", "noise'.*expected a number", noise="0.05"),
    wcase("noise-bool", "noise'.*expected a number", noise=True),
    wcase("gamma-one", "gamma'.*<= 0.995", gamma=1.0),
    wcase("gamma-near-one", "gamma'.*<= 0.995", gamma=0.9999),
    wcase("gamma-zero", "gamma'.*> 0", gamma=0),
    wcase("gamma-inf", "gamma'.*finite", gamma=float("inf")),
    wcase("gridsize-zero", "gridsize'.*> 0", gridsize=0),
    wcase("gridsize-nan", "gridsize'.*finite", gridsize=float("nan")),
    wcase("gridsize-tiny", "dimensions'.*needs .* for its transition law", gridsize=1e-300),
    wcase("dimensions-300", "dimensions'.*300 x 300 grid.*GiB.*largest square grid that fits is \\d+ x \\d+",
          dimensions=[299, 299], offset=[149.5, 149.5]),
    wcase("dimensions-5000", "dimensions'.*5000 x 5000 grid.*TiB", dimensions=[4999, 4999], offset=[0, 0]),
    wcase("dimensions-string", "dimensions'", dimensions=[3, "2"]),
    wcase("dimensions-one-number", "dimensions'.*point", dimensions=[3]),
    wcase("dimensions-negative", "dimensions'.*>= 0", dimensions=[-3, 2]),
    wcase("dimensions-fraction", "dimensions'.*whole number of gridsize", dimensions=[2.5, 2]),
    wcase("offset-nan", "offset'.*finite", offset=[float("nan"), 1.0]),
    wcase("exit-reward-nan", "exit_reward'.*finite", exit_reward=float("nan")),
    wcase("exit-reward-huge", "exit_reward'.*<= 1000, got 1e\\+300", exit_reward=1e300),
    wcase("exit-reward-large-negative", "exit_reward\\[0\\]'.*>= -1000", exit_reward=[-1e6]),
    wcase("exit-reward-string", "exit_reward'", exit_reward="1"),
    wcase("exit-reward-list-length", "exit_reward'.*list of 1 numbers", exit_reward=[1, 2]),
    wcase("exit-reward-list-nan", "exit_reward\\[0\\]'.*finite", exit_reward=[float("nan")]),
    wcase("b-nan", "b_values\\['default'\\]'.*finite", b_values={"default": float("nan")}),
    wcase("b-inf", "b_values\\['default'\\]'.*finite", b_values={"default": float("inf")}),
    wcase("b-negative", "b_values\\['default'\\]'.*>= 0", b_values={"default": -0.1}),
    wcase("b-string", "b_values\\['default'\\]'.*threshold", b_values={"default": "0.1"}),
    wcase("b-huge", "b_values\\['c'\\]'.*<= 1000000000", b_values={"c": 1e300}),
    wcase("b-unknown-id", "b_values\\['x'\\]'.*names no obstacle", b_values={"default": 0.1, "x": 0.1}),
    wcase("b-missing", "b_values\\['c'\\]'.*missing", b_values={}),
    wcase("b-list", "b_values'", b_values=[0.1]),
    wcase("nu0-on-exit", "nu0\\[0\\]'.*is an exit", nu0=[[3, 2]]),
    wcase("nu0-outside", "nu0\\[0\\]'.*inside the 4x3 grid", nu0=[[9, 9]]),
    wcase("nu0-fraction", "nu0\\[0\\]'", nu0=[[1.5, 0]]),
    wcase("nu0-bool", "nu0\\[0\\]'", nu0=[[True, 0]]),
    wcase("nu0-empty", "nu0'.*non-empty", nu0=[]),
    wcase("nu0-twice", "nu0\\[1\\]'.*twice", nu0=[[0, 0], [0, 0]]),
    wcase("actions-empty", "actions'.*non-empty", actions=[]),
    wcase("actions-fraction", "actions\\[1\\]'", actions=[[0, -1], [1, 0.5]]),
    wcase("actions-duplicate", "actions'.*same move twice", actions=[[0, 1], [0, 1]]),
    wcase("actions-huge", "actions\\[0\\]'.*<= 1000000", actions=[[10 ** 30, 0], [0, 1]]),
    wcase("exits-empty", "exits'.*at least one", exits=[]),
    wcase("exits-string-point", "exits\\[0\\]'", exits=[[["a", 1], [1, 1]]]),
    wcase("exits-outside", "exits\\[0\\]\\[0\\]'.*outside the world bounds", exits=[[[30, 2], [30, 2]]]),
    wcase("exit-in-obstacle", "exits\\[0\\]'.*inside obstacle", exits=[[[1, 1], [1, 1]]]),
    wcase("exits-overlap-rewards", "exits\\[1\\]'.*also in exits\\[0\\].*exit_reward\\[0\\] = 1, exit_reward\\[1\\] = 2",
          exits=[[[3, 2], [3, 2]], [[3, 0], [3, 2]]], exit_reward=[1, 2]),
    wcase("obstacles-list", "obstacles'.*dict", obstacles=[[[1, 1], [2, 1]]]),
    wcase("missing-noise", "noise'.*missing", noise=_DROP),
    wcase("unknown-field", "nosie'.*did you mean 'noise'", nosie=0.1),
    wcase("reward-class", "reward_class'", reward_class=1),
    wcase("infer-dimensions-string", "infer_dimensions'.*true or false", infer_dimensions="yes"),
    wcase("b-units", "b_units'", b_units="percent"),
    # --- files that are not what they claim: demonstrations
    ("demos-directory", "sgda_cirl", lambda t, m: [f"expert.demos={t}"], r"config key 'expert.demos': .*is a directory"),
    ("demos-empty", "sgda_cirl", lambda t, m: [f"expert.demos={_bytes(t, b'', 'd.pt')}"],
     r"config key 'expert.demos': .*is empty"),
    ("demos-missing", "sgda_cirl", lambda t, m: [f"expert.demos={t / 'none.pt'}"],
     r"config key 'expert.demos': .*no such"),
    ("demos-corrupt", "sgda_cirl", lambda t, m: [f"expert.demos={_bytes(t, b'garbage' * 50, 'd.pt')}"],
     r"config key 'expert.demos': .*truncated, corrupt"),
    ("demos-truncated", "sgda_cirl", lambda t, m: [f"expert.demos={_bytes(t, m['demos'].read_bytes()[:300], 'd.pt')}"],
     r"config key 'expert.demos': .*cannot be read"),
    ("demos-json-text", "sgda_cirl", lambda t, m: [f"expert.demos={_world(t)}"], r"cannot be read as a cirl-rl"),
    ("demos-a-tensor", "sgda_cirl", lambda t, m: [f"expert.demos={_pt(t, torch.zeros(3))}"],
     r"config key 'expert.demos': .*not a cirl-rl demonstrations file \(field 'format'"),
    ("demos-pickled-object", "sgda_cirl", lambda t, m: [f"expert.demos={_pt(t, NotTensors())}"],
     r"holds objects other than tensors"),
    ("demos-no-keys", "sgda_cirl", lambda t, m: [f"expert.demos={_pt(t, _demos_payload(m, demos={}))}"],
     r"field 'demos': lacks the keys"),
    ("demos-bad-batch", "sgda_cirl", lambda t, m: [f"expert.demos={_pt(t, _demos_payload(m, batch_size=[0]))}"],
     r"field 'batch_size'"),
    ("demos-no-world", "sgda_cirl", lambda t, m: [f"expert.demos={_pt(t, _demos_payload(m, world=None))}"],
     r"field 'world'"),
    ("demos-state-out-of-range", "sgda_cirl",
     lambda t, m: [f"expert.demos={_pt(t, _demos_payload(m, demos={**_demos_payload(m)['demos'], 'observation': _demos_payload(m)['demos']['observation'] + 100}))}"],  # noqa: E501
     r"field 'demos.observation': values in .* outside \[0, 12\)"),
    ("demos-float-actions", "sgda_cirl",
     lambda t, m: [f"expert.demos={_pt(t, _demos_payload(m, demos={**_demos_payload(m)['demos'], 'action': _demos_payload(m)['demos']['action'].float()}))}"],  # noqa: E501
     r"field 'demos.action': expected integers"),
    ("demos-other-world", "sgda_cirl", lambda t, m: [f"world={_world(t, noise=0.1)}", f"expert.demos={m['demos']}"],
     r"config key 'expert.demos': .*recorded in world \w+ but are loaded against world \w+ .*fields that differ: noise"),
    # --- files that are not what they claim: checkpoints (resume)
    ("resume-directory", "sgda_cirl", lambda t, m: [f"resume={t}"], r"config key 'resume': .*is a directory"),
    ("resume-empty", "sgda_cirl", lambda t, m: [f"resume={_bytes(t, b'', 'c.pt')}"], r"config key 'resume': .*is empty"),
    ("resume-missing", "sgda_cirl", lambda t, m: [f"resume={t / 'c.pt'}"], r"config key 'resume': .*no such"),
    ("resume-corrupt", "sgda_cirl", lambda t, m: [f"resume={_bytes(t, PICKLE_GARBAGE, 'c.pt')}"],
     r"config key 'resume': .*truncated, corrupt"),
    ("resume-a-tensor", "sgda_cirl", lambda t, m: [f"resume={_pt(t, torch.ones(2))}"],
     r"config key 'resume': .*not a cirl-rl training checkpoint"),
    ("resume-demos-file", "sgda_cirl", lambda t, m: [f"resume={m['demos']}"],
     r"config key 'resume': .*not a cirl-rl training checkpoint"),
    ("resume-pickled-object", "sgda_cirl", lambda t, m: [f"resume={_pt(t, {'state': NotTensors()})}"],
     r"config key 'resume': .*holds objects other than tensors"),
    ("resume-other-world", "sgda_cirl", lambda t, m: [f"world={_world(t, 'other.json', noise=0.1)}",
                                                      f"resume={m['checkpoint']}"],
     r"config key 'resume': .*the checkpoint's world \w+ \(.*w\.json\) is not this run's world \w+ \(.*other\.json\); "
     r"fields that differ: noise"),
    ("resume-other-config", "sgda_cirl", lambda t, m: [f"resume={m['checkpoint']}", "optim.eta_w=0.1"],
     r"config key 'resume': .*trained with another config \(optim.eta_w: 0.3 -> 0.1\)"),
    ("resume-past-max-iter", "sgda_cirl", lambda t, m: [f"resume={m['checkpoint']}", "max_iter=1"],
     r"config key 'resume': .*at iteration 2, past max_iter=1"),
    # --- output folders
    ("output-dir-is-file", "sgda_cirl", lambda t, m: [f"output.dir={_bytes(t, b'x', 'file')}"],
     r"config key 'output.dir': .* is a file"),
    ("output-dir-under-file", "sgda_cirl", lambda t, m: [f"output.dir={_bytes(t, b'x', 'file') / 'sub'}"],
     r"config key 'output.dir': .* lies under .* a file"),
    ("output-dir-holds-a-run", "sgda_cirl", lambda t, m: [f"output.dir={m['checkpoint'].parent}"],
     r"config key 'output.dir': .* already holds the outputs of a run \(checkpoint.pt, summary.json\)"),
    # --- make_expert's keys
    ("make-expert-beta-zero", "make_expert", lambda t, m: ["beta=0"], r"config key 'beta' must be > 0"),
    ("make-expert-beta-nan", "make_expert", lambda t, m: ["beta=.nan"], r"'beta'.*finite"),
    ("make-expert-beta-inf", "make_expert", lambda t, m: ["beta=.inf"], r"'beta'.*finite"),
    ("make-expert-n-zero", "make_expert", lambda t, m: ["n=0"], r"'n' must be >= 1"),
    ("make-expert-n-fraction", "make_expert", lambda t, m: ["n=1.5"], r"'n'"),
    ("make-expert-horizon-negative", "make_expert", lambda t, m: ["horizon=-5"], r"'horizon' must be >= 1"),
    ("make-expert-gamma-one", "make_expert", lambda t, m: ["gamma=1"], r"'gamma' must be > 0 and <= 0.995"),
    ("make-expert-seed-negative", "make_expert", lambda t, m: ["seed=-1"], r"'seed'"),
    ("make-expert-huge-sample", "make_expert", lambda t, m: ["n=1e9", "horizon=1e9"], r"'n' x 'horizon'.*GiB"),
    ("make-expert-out-file", "make_expert", lambda t, m: [f"out={_bytes(t, b'x', 'file')}"],
     r"config key 'out': .* is a file"),
    ("make-expert-world-dir", "make_expert", lambda t, m: [f"world={t}"], r"config key 'world': .*is a directory"),
    ("make-expert-world-nan", "make_expert", lambda t, m: [f"world={_world(t, gamma=float('nan'))}"],
     r"field 'gamma'.*finite"),
    ("make-expert-unknown-key", "make_expert", lambda t, m: ["bta=1"], r"unknown config key 'bta'"),
    # --- config keys (the lead's schema): the line names the key
    ("config-runs-zero", "sgda_cirl", lambda t, m: ["runs=0"], r"'runs'"),
    ("config-runs-negative", "sgda_cirl", lambda t, m: ["runs=-1"], r"'runs'"),
    ("config-eta-q-inf", "sgda_cirl", lambda t, m: ["optim.eta_q=.inf"], r"'optim.eta_q'"),
    ("config-eta-q-nan", "sgda_cirl", lambda t, m: ["optim.eta_q=.nan"], r"'optim.eta_q'"),
    ("config-max-iter-fraction", "sgda_cirl", lambda t, m: ["max_iter=1.5"], r"'max_iter'"),
    ("config-max-iter-negative", "sgda_cirl", lambda t, m: ["max_iter=-3"], r"'max_iter'"),
    ("config-beta-zero", "sgda_cirl", lambda t, m: ["beta=0"], r"'beta'"),
    ("config-empty-variant", "sgda_cirl", lambda t, m: ["config="], r"config"),
    ("config-unknown-key", "sgda_cirl", lambda t, m: ["optim.eta_qq=1"], r"'optim.eta_qq'.*did you mean 'optim.eta_q'"),
    ("config-wrong-type", "sgda_cirl", lambda t, m: ["runs=abc"], r"'runs'"),
    ("config-batch-size-zero", "sgda_cirl", lambda t, m: ["collector.batch_size=0"], r"'collector.batch_size'"),
    ("config-expert-beta-nan", "sgda_cirl", lambda t, m: ["expert.beta=.nan"], r"'expert.beta'"),
    ("config-n-trajectories-zero", "sgda_cirl", lambda t, m: ["expert.n_trajectories=0"], r"'expert.n_trajectories'"),
    ("config-eval-every-zero", "sgda_cirl", lambda t, m: ["hooks.eval_every=0"], r"'hooks.eval_every'"),
    ("config-threads-zero", "sgda_cirl", lambda t, m: ["threads=0"], r"'threads'"),
    ("config-radius-negative", "sgda_cirl", lambda t, m: ["projection.radius=-1"], r"'projection.radius'"),
    ("config-no-equals", "sgda_cirl", lambda t, m: ["runs"], r"override 'runs': expected key=value"),
    ("config-unknown-variant", "sgda_cirl", lambda t, m: ["config=nope"], r"config 'nope': no such file"),
    ("config-section-as-value", "sgda_cirl", lambda t, m: ["optim=1"], r"'optim'"),
    ("config-expert-method", "sgda_cirl", lambda t, m: ["expert.method=newton"], r"'expert.method'"),
    ("gda-runs-zero", "gda_cirl", lambda t, m: ["runs=0"], r"'runs'"),
    ("gda-world-nan", "gda_cirl", lambda t, m: [f"world={_world(t, noise=float('nan'))}"], r"field 'noise'"),
]

#: config-key cases that the typed schema (cirl_rl.core.schema) answers; xfail while it is absent
LEAD_CASES: set[str] = set() if _has_schema() else {"config-runs-zero", "config-runs-negative", "config-eta-q-inf", "config-eta-q-nan",
              "config-max-iter-fraction", "config-max-iter-negative", "config-beta-zero", "config-empty-variant",
              "config-wrong-type", "config-batch-size-zero", "config-expert-beta-nan", "config-n-trajectories-zero",
              "config-eval-every-zero", "config-threads-zero", "config-radius-negative", "config-section-as-value",
              "config-expert-method", "gda-runs-zero"}


def _params():
    for cid, recipe, build, pattern in CASES:
        marks = [LEAD] if cid in LEAD_CASES else []
        yield pytest.param(recipe, build, pattern, id=cid, marks=marks)


def test_the_corpus_is_large():
    assert len(CASES) >= 60 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("recipe,build,pattern", list(_params()))
def test_bad_input_exits_2_with_one_line(recipe, build, pattern, made, tmp_path, capfd, monkeypatch):
    import re

    monkeypatch.setenv("CIRL_RL_CACHE", str(tmp_path / "cache"))
    case = tmp_path / "case"
    case.mkdir()
    argv = build(case, made)
    out = tmp_path / "out"
    if recipe == "make_expert":
        base = [f"out={out}", "n=20", "horizon=20"]
    else:
        base = [f"world={_world(tmp_path)}", f"output.dir={out}", *FAST]
    given = {a.split("=", 1)[0] for a in argv if "=" in a}
    base = [a for a in base if a.split("=", 1)[0] not in given]   # a case's key replaces the base's (a key twice
    code, err, seconds = _run(recipe, base + argv, capfd)          # on the command line is refused)
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2, f"exit {code}, stderr: {err[-800:]}"
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert re.search(pattern, lines[0]), lines[0]
    assert "weights_only" not in err and "np.float64" not in err and "tensor(" not in err
    assert seconds < 10
    if "output.dir" not in pattern and "'out'" not in pattern:
        assert not out.exists(), "a rejected run wrote its output folder"


# ------------------------------------------------------------------------------------------- end to end
_PROBE = """
import atexit, runpy, sys
atexit.register(lambda: print("HEAVY", "torch" in sys.modules, "cvxpy" in sys.modules, file=sys.stderr))
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _subprocess(*argv: str, cwd=ROOT) -> tuple[int, str, float]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _PROBE, *argv], cwd=cwd, capture_output=True, text=True, timeout=60,
                       env=env)
    return p.returncode, p.stderr, time.perf_counter() - t0


@pytest.mark.parametrize("recipe,args,pattern", [
    ("recipes/sgda_cirl.py", ["world=envs"], r"config key 'world': envs: is a directory"),
    ("recipes/gda_cirl.py", ["world=envs/gridworld_6x6.json", "max_iter=1.5"], r"'max_iter'"),
    ("recipes/make_expert.py", ["world=README.md"], r"README.md: not valid JSON"),
], ids=["sgda-world-directory", "gda-config-key", "make-expert-world-not-json"])
def test_config_and_world_errors_answer_before_torch_is_imported(recipe, args, pattern):
    import re

    code, err, seconds = _subprocess(recipe, *args)

    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("HEAVY")]
    assert code == 2 and "Traceback" not in err, err
    assert len(lines) == 1 and re.search(pattern, lines[0]), err
    assert "HEAVY False False" in err, "torch or cvxpy was imported before the input was checked"
    assert seconds < 10


def test_a_corrupt_demonstrations_file_exits_2_end_to_end(tmp_path):
    bad = tmp_path / "demos.pt"
    bad.write_bytes(b"\x80\x04not a zip file at all" * 10)
    code, err, seconds = _subprocess("recipes/sgda_cirl.py", f"expert.demos={bad}", f"output.dir={tmp_path / 'o'}")
    assert code == 2 and "Traceback" not in err and "weights_only" not in err, err
    assert "config key 'expert.demos'" in err and seconds < 20
    assert not (tmp_path / "o").exists()


def test_light_modules_do_not_import_torch_or_cvxpy():
    code = ("import sys; import cirl_rl.model.world, cirl_rl.core.config, cirl_rl.core.io, cirl_rl.app.experiment, cirl_rl.core.cache; "
            "print('torch' in sys.modules); import cirl_rl.model.constrained; print('cvxpy' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False", "False"]
