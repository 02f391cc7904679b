"""The LMDP policies of the quadruped as controllers the controller process runs.

``quadruped_controller(policy, params)`` builds an :class:`LMDPController` (``reset(info)``,
``act(observation, t_s)``, the contract of :mod:`controller.api`) from a plain JSON-able
params dict, as ``learn_quadruped_params`` (``hil.learn_lmdp``) writes it.
The policies (``LMDP_POLICIES``), all on the learned desirabilities z_i = W[i]ᵀφ(s) and the
constant B of eq. (22):

* ``lmdp-primitive-1`` .. ``-3``: u_i = σ² Bᵀ ∂ln z_i/∂s (eq. 13), walk to landmark i;
* ``lmdp-composite``: u'_z of eq. (16)-(17), the primitives mixed with the task weights w of eq. (14);
* ``lmdp-composite-learning``: u'*_z, the composite as the base plus the correction learned
  on the composite task's cost with the composite as the passive dynamics;
* ``lmdp-scratch``: u*_z, learned on the composite task's cost from the CPG alone;
* ``lmdp-value-weighted``: u'_v of eq. (18) with the weights the exhaustive search chose.

**Rates.** The CPG and the hip servos run on the robot side (``plant.quadruped``), as a
motor controller would; this controller only sends hip offsets u. It takes an LMDP
decision every h = ``params["walker"]["decision_ticks"] / params["walker"]["rate_hz"]``
seconds (one stride, 1 s by default) at whatever control rate the run uses: at
:meth:`LMDPController.reset` the tick counts of the walker spec (decision period, heading
window, ramp) are rescaled from the rate the params were learned at to ``info["rate_hz"]``,
so the same seconds hold at 10 Hz or 50 Hz (h·rate must be a whole number of ticks).
Between decision points it holds its decision: the command moves linearly from the
previous action to the new one over the ramp (half a stride by default) and then stays
there until the next decision (``controller.lmdp_quadruped.WalkerController``). A tick
between decisions only computes the ramp; a decision tick costs one evaluation of the
Gaussian bases and their gradients.

**Noise.** The LMDP's optimal policy is stochastic (eq. 2-3): ``noise_std`` (σ/√h per
decision) defaults to the noise the policy was learned and evaluated with; pass 0 for its
mean action. The noise comes from a generator seeded by ``noise_seed``, so a run is
reproducible in lockstep.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller import lmdp
from controller.lmdp_quadruped import PolicyTerm, WalkerController, WalkerPolicy, WalkerSpec

__all__ = ["LMDP_POLICIES", "PARAMS_FORMAT", "policy_from_params", "quadruped_controller", "LMDPController", "LMDPParamsController"]

LMDP_POLICIES = ("lmdp-primitive-1", "lmdp-primitive-2", "lmdp-primitive-3", "lmdp-composite", "lmdp-composite-learning",
                 "lmdp-scratch", "lmdp-value-weighted")
#: The ``format`` key of a params dict this module reads.
PARAMS_FORMAT = "lmdp-quadruped/1"
_REQUIRED = ("walker", "basis", "B", "sigma", "noise_std", "W", "composite_weights", "value_weights")


def _check_params(params: Any) -> dict:
    if not isinstance(params, dict):
        raise ValueError(f"params: expected a dict (the JSON written by learn_quadruped_params), got {type(params).__name__}")
    fmt = params.get("format")
    if fmt != PARAMS_FORMAT:
        raise ValueError(f"params format={fmt!r}: expected {PARAMS_FORMAT!r} (LMDP quadruped parameters; "
                         "run `hil learn --task quadruped`)")
    missing = [k for k in _REQUIRED if k not in params]
    if missing:
        raise ValueError(f"params: missing {', '.join(missing)} (expected the keys {', '.join(_REQUIRED)})")
    return params


def policy_from_params(policy: str, params: dict) -> WalkerPolicy:
    """The :class:`WalkerPolicy` of one of ``LMDP_POLICIES`` from a params dict."""
    if policy not in LMDP_POLICIES:
        raise ValueError(f"policy={policy!r}: expected one of {', '.join(LMDP_POLICIES)}")
    p = _check_params(params)
    basis = lmdp.GaussianBasis(centres=np.asarray(p["basis"]["centres"], dtype=float),
                               precisions=np.asarray(p["basis"]["precisions"], dtype=float))
    W = np.asarray(p["W"], dtype=float)
    base: tuple[PolicyTerm, ...] = ()
    correction = None
    if policy.startswith("lmdp-primitive-"):
        i = int(policy.rsplit("-", 1)[1]) - 1
        if not 0 <= i < W.shape[0]:
            raise ValueError(f"policy={policy!r}: params hold {W.shape[0]} primitives")
        base = (PolicyTerm("primitive", W[i]),)
    elif policy in ("lmdp-composite", "lmdp-composite-learning"):
        base = (PolicyTerm("composite", W, p["composite_weights"]),)
    elif policy == "lmdp-value-weighted":
        base = (PolicyTerm("value_weighted", W, p["value_weights"]),)
    if policy in ("lmdp-composite-learning", "lmdp-scratch"):
        key = "composite_learning_w" if policy == "lmdp-composite-learning" else "scratch_w"
        w = p.get(key)
        if w is None:
            raise ValueError(f"policy={policy!r}: params have no {key!r} (learn with composite_episodes >= 1)")
        correction = PolicyTerm("primitive", np.asarray(w, dtype=float))
    return WalkerPolicy(basis, np.asarray(p["B"], dtype=float), float(p["sigma"]), base=base, correction=correction,
                        z_floor=float(p.get("z_floor", 1e-12)))


def rescaled_spec(spec: WalkerSpec, rate_hz: float) -> WalkerSpec:
    """``spec`` at another control rate: the same decision period, heading window and ramp in seconds."""
    rate_hz = float(rate_hz)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz={rate_hz!r}: expected a positive control rate")
    factor = rate_hz / spec.rate_hz
    ticks = {}
    for name in ("decision_ticks", "heading_window_ticks", "ramp_ticks"):
        v = getattr(spec, name) * factor
        if abs(v - round(v)) > 1e-9 or round(v) < 1:
            raise ValueError(f"rate_hz={rate_hz:g}: {name}={getattr(spec, name)} at {spec.rate_hz:g} Hz is {v:g} ticks "
                             f"(expected a whole number; the LMDP step is {spec.h_s:g} s)")
        ticks[name] = int(round(v))
    d = spec.to_dict()
    d.update(ticks, rate_hz=rate_hz)
    return WalkerSpec(**d)


class LMDPController:
    """One LMDP policy flying the quadruped: ``reset(info)`` / ``act(observation, t_s) -> hip offsets``.

    ``policy`` (a :class:`WalkerPolicy`, or None for the CPG alone plus noise), ``spec`` (the
    walker spec at the rate it was learned at; rescaled to ``info["rate_hz"]`` at reset),
    ``noise_std`` (σ/√h per decision), ``noise_seed``. ``decisions``: the LMDP decisions
    since the last reset (tick, state, base and correction actions, applied action).
    """

    def __init__(self, policy: WalkerPolicy | None, spec: WalkerSpec, *, noise_std: float = 0.0, noise_seed: int = 0,
                 name: str = "lmdp") -> None:
        self.policy, self.spec, self.noise_std, self.noise_seed, self.name = policy, spec, float(noise_std), int(noise_seed), name
        self._inner = WalkerController(policy, spec, noise_std=self.noise_std, noise_seed=self.noise_seed)

    def reset(self, info: dict) -> None:
        spec = self.spec if info is None or "rate_hz" not in info else rescaled_spec(self.spec, info["rate_hz"])
        self._inner = WalkerController(self.policy, spec, noise_std=self.noise_std, noise_seed=self.noise_seed)
        self._inner.reset(info)

    def act(self, observation, t_s: float) -> np.ndarray:
        return self._inner.act(observation, t_s)

    @property
    def decisions(self):
        return self._inner.decisions

    @property
    def active_spec(self) -> WalkerSpec:
        """The walker spec at the rate of the last reset."""
        return self._inner.spec


def quadruped_controller(policy: str, params: dict, *, noise_std: float | None = None, noise_seed: int = 0) -> LMDPController:
    """The controller of ``policy`` (one of ``LMDP_POLICIES``) from a params dict.

    ``noise_std``: σ/√h per decision; None: the noise the params were learned with
    (``params["noise_std"]``), 0: the policy's mean action."""
    p = _check_params(params)
    spec = WalkerSpec(**p["walker"])
    noise = float(p["noise_std"]) if noise_std is None else float(noise_std)
    if not (math.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise_std={noise_std!r}: expected a finite number >= 0")
    return LMDPController(policy_from_params(policy, p), spec, noise_std=noise, noise_seed=noise_seed, name=policy)


class LMDPParamsController:
    """A plug-in for ``hil run --controller controller.lmdp_controller:LMDPParamsController --params FILE``.

    Built with no arguments (as plug-ins are); at reset it reads the params from
    ``info["params"]`` and flies ``params["policy"]`` (default ``lmdp-composite``) with
    ``params.get("run_noise_std")`` (default: the learned noise) and ``params.get("run_noise_seed", 0)``.
    """

    def __init__(self) -> None:
        self._ctrl: LMDPController | None = None

    def reset(self, info: dict) -> None:
        params = (info or {}).get("params")
        if params is None:
            raise ValueError("info has no 'params': run with --params FILE (the JSON of learn_quadruped_params)")
        self._ctrl = quadruped_controller(params.get("policy", "lmdp-composite"), params,
                                          noise_std=params.get("run_noise_std"), noise_seed=int(params.get("run_noise_seed", 0)))
        self._ctrl.reset(info)

    def act(self, observation, t_s: float) -> np.ndarray:
        if self._ctrl is None:
            raise RuntimeError("act() before reset(info)")
        return self._ctrl.act(observation, t_s)
