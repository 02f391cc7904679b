"""LMDP parameters of the quadruped for ``hil learn --task quadruped`` and ``hil run --policy lmdp-*``.

One learning run of the quadruped experiment (``hil.experiments.quadruped``: primitives on
passive walks, B of eq. (22), composite + learning, from scratch, the value-weighted
weights by exhaustive search) gives every LMDP policy's parameters in one JSON document
(``controller.lmdp_controller.PARAMS_FORMAT``), cached like CAFVI's under ``HIL_CACHE``
by a hash of the code they depend on, or written where ``--out`` says.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def lmdp_policies() -> tuple[str, ...]:
    from controller.lmdp_controller import LMDP_POLICIES

    return LMDP_POLICIES


def settings(quick: bool = False):
    """The experiment's default budget, or a small one (``quick``: minutes -> seconds, for tests)."""
    import dataclasses

    from hil.experiments.quadruped.settings import ExperimentConfig

    cfg = ExperimentConfig()
    if quick:
        cfg = dataclasses.replace(cfg, passive_episodes=12, composite_episodes=4, final_episodes=2, eval_episodes=2, value_grid=((0.0, 1.0), (0.0, 1.0), (0.0,)),
                                  value_search_episodes=1, heldout_folds=2)
    return cfg


def code_version() -> str:
    """A hash of the code the LMDP parameters depend on (learner, policies, walker, task, world)."""
    from controller import lmdp, lmdp_controller, lmdp_quadruped
    from plant import quadruped, quadruped_tasks

    experiment = sorted((Path(__file__).parent / "experiments" / "quadruped").glob("*.py"))  # the learning runs
    files = [Path(m.__file__) for m in (lmdp, lmdp_quadruped, lmdp_controller, quadruped, quadruped_tasks)] + experiment
    blob = b"".join(f.read_bytes() for f in files)
    return hashlib.sha256(blob).hexdigest()[:12]


def cache_path(seed: int, quick: bool) -> Path:
    from hil.learn import cache_dir

    return cache_dir() / f"quadruped-lmdp-{'quick-' if quick else ''}s{seed}-{code_version()}.json"


def learn(seed: int = 0, quick: bool = False, progress=None) -> dict:
    from hil.experiments.quadruped.params import learn_quadruped_params

    return learn_quadruped_params(settings(quick), seed, progress=progress)


def cached_params(seed: int = 0, quick: bool = False, announce=None) -> dict:
    path = cache_path(seed, quick)
    if path.is_file():
        if announce:
            announce(f"using cached LMDP parameters for quadruped: {path}")
        return json.loads(path.read_text())
    if announce:
        announce(f"learning the quadruped's LMDP policies (cached afterwards in {path.parent}); this takes minutes...")
    from hil.learn import store_params

    params = learn(seed, quick)
    store_params(path, params)
    return params


def load_params(path: str | Path) -> dict:
    """A params file written by ``hil learn --task quadruped``; ValueError if it is not one."""
    from controller.lmdp_controller import PARAMS_FORMAT
    from hil.learn import _read_json

    params = _read_json(path)
    if params.get("format") != PARAMS_FORMAT:
        raise ValueError(f"params file {str(path)!r}: not LMDP quadruped parameters (format {PARAMS_FORMAT!r}; "
                         "write them with `hil learn --task quadruped`)")
    return params


def params_for(cfg, announce=None) -> dict:
    return load_params(cfg.params) if cfg.params else cached_params(seed=0, announce=announce)


def main(args) -> int:
    """``hil learn --task quadruped [--out FILE] [--seed N] [--quick]``."""
    import time

    seed = int(getattr(args, "seed", 0) or 0)
    quick = bool(getattr(args, "quick", False))
    t0 = time.monotonic()
    params = learn(seed, quick)
    elapsed = time.monotonic() - t0
    from hil.learn import store_params

    out = Path(args.out) if getattr(args, "out", None) else cache_path(seed, quick)
    store_params(out, params)
    d = params.get("diagnostics", {})
    print(f"learned the quadruped's LMDP policies ({', '.join(lmdp_policies())}) in {elapsed:.1f} s; "
          f"value-weighted weights {params['value_weights']}; held-out error of the fits {d.get('heldout_error')}")
    print(f"written to {out}; fly one with `hil run --task quadruped --policy lmdp-composite --params {out}`")
    return 0
