"""The design: a neural residual on top of the GCAS, active below a learned altitude threshold.

A design is a dict PyTree of *normalised* parameters, every one uniform on
``[-B, B]`` under the prior (a smooth uniform box,
:class:`mjx_robust.priors.SmoothUniform`; ``B = prior_box``, default 1, walls of
``wall_sharpness`` 4, i.e. the density halves at the box edge and falls by e every
``B / 2`` beyond it):

* ``w1, b1, w2, b2, w3, b3``: an MLP ``features (15) -> 32 -> 32 -> 4`` with tanh
  hidden units. A layer's real weights and biases are the normalised values times
  ``gain / sqrt(fan_in)``: ``weight_gain`` (default 4) for the two hidden layers,
  ``output_gain`` (default 0.5) for the output layer.
* ``threshold``: the altitude below which the residual acts, mapped linearly
  from ``[-B, B]`` to ``[threshold_low_ft, threshold_high_ft]`` (default 500 to
  2000 ft) and held at those ends outside the box.

Why these defaults (measurements: ``benchmarks/f16/README.md``, "Parametrisation"):

* ``output_gain`` 0.5: a prior design is a *small* correction to the GCAS, as a
  residual controller should start -- over prior designs and flight states the
  residual's RMS is ~22 % of full scale, and a prior design's crash rate is close
  to the GCAS's own -- while the box still holds designs that use most of the
  authority (an output layer aligned with the hidden features saturates the tanh).
* ``weight_gain`` 4: the hidden layers' pre-activations are O(1), so the tanh
  units are nonlinear features of the state rather than a near-linear map; with
  gain 1 gradient repair (DR) hardly moved in 30 rounds, with gain 4 it cut the
  crash rate from ~0.33 to ~0.09.
* ``B = 1`` with soft walls: the paper's ``tau_x = 1e-2`` is then a real step
  (noise ``sqrt(2 tau) = 0.14`` per coordinate, 14 % of the half-width; drift
  ``tau * grad`` with a gradient norm of ~25-40). With ``B = 10`` (the earlier
  default, the same real weights at gain 0.1) the same ``tau`` moves the real
  weights 10x less per step (100x less drift): MALA in 100 rounds and DR in 30
  left the crash rate where the prior sample had it (~0.30-0.32). Sharp walls (sharpness 50) at ``B = 1`` make almost
  every proposal leave the box in one of the 1701 coordinates (acceptance 1e-19 on
  the prior alone); sharpness 4 gives walls a few noise steps wide.
* threshold in ``[500, 2000]`` ft, held at the ends: with ``[0, 2000]`` and a linear
  map, 4 to 5 of MALA's 10 chains pushed the threshold through the soft wall to
  below the ground, where the residual is off, the cost is the GCAS's alone and
  flat in all 1700 network parameters -- a region of large prior volume that holds
  the chains. With the residual always acting in the last 500 ft, MALA's chains
  improved (median crash rate 0.31 -> 0.22 over the chains at round 30) and DR was
  unchanged.

The residual's output is ``tanh`` of the last layer times per-channel scales, added
to the GCAS reference ``(Nz, ps, Ny+r, throttle)``, and multiplied by a smooth
gate ``sigmoid((threshold - h) / switch_width_ft)``. The gate is smooth on
purpose: the cost then has a gradient with respect to the threshold (a hard
switch would make it zero almost everywhere).

The features are the aircraft state as the controller sees it: speed and
altitude offsets, alpha, beta, sin and cos of roll and pitch (sin and cos of
each angle, not the cos(sin(.)) of the reference implementation), body rates,
engine power and the GCAS mode (one-hot).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.systems.f16.control import IDX

__all__ = ["PolicyConfig", "N_FEATURES", "design_prior", "features", "residual_reference", "gate", "threshold_ft", "zero_residual_design"]

N_FEATURES = 15
N_OUTPUTS = 4


class PolicyConfig(NamedTuple):
    hidden: int = 32
    prior_box: float = 1.0  # B: every design parameter is uniform on [-B, B]
    weight_gain: float = 4.0  # g: a hidden layer's real weight or bias is theta * g / sqrt(fan_in)
    output_gain: float = 0.5  # the same for the output layer (small: a prior residual is a small correction)
    wall_sharpness: float = 4.0  # SmoothUniform wall steepness, in units of 1 / box width
    threshold_low_ft: float = 500.0
    threshold_high_ft: float = 2000.0
    switch_width_ft: float = 50.0  # width of the sigmoid gate
    scale_nz: float = 3.0  # g
    scale_ps: float = 1.0  # rad/s
    scale_ny_r: float = 0.5
    scale_throttle: float = 0.5

    def check(self) -> None:
        if not self.prior_box > 0:
            raise ConfigError(f"f16: prior_box must be > 0; got {self.prior_box}")
        if not self.weight_gain > 0:
            raise ConfigError(f"f16: weight_gain must be > 0; got {self.weight_gain}")
        if not self.output_gain > 0:
            raise ConfigError(f"f16: output_gain must be > 0; got {self.output_gain}")
        if not self.wall_sharpness > 0:
            raise ConfigError(f"f16: wall_sharpness must be > 0; got {self.wall_sharpness}")
        if self.hidden < 1:
            raise ConfigError(f"f16: hidden must be >= 1; got {self.hidden}")
        if not self.threshold_high_ft > self.threshold_low_ft:
            raise ConfigError(f"f16: need threshold_high_ft > threshold_low_ft; got {self.threshold_low_ft} .. {self.threshold_high_ft}")
        if not self.switch_width_ft > 0:
            raise ConfigError(f"f16: switch_width_ft must be > 0; got {self.switch_width_ft}")
        for name in ("scale_nz", "scale_ps", "scale_ny_r", "scale_throttle"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"f16: {name} must be >= 0; got {getattr(self, name)}")

    def shapes(self) -> dict[str, tuple[int, ...]]:
        h = self.hidden
        return {
            "w1": (N_FEATURES, h),
            "b1": (h,),
            "w2": (h, h),
            "b2": (h,),
            "w3": (h, N_OUTPUTS),
            "b3": (N_OUTPUTS,),
            "threshold": (),
        }


def design_prior(cfg: PolicyConfig) -> priors.Joint:
    """Smooth uniform on ``[-B, B]`` for every normalised design parameter."""
    cfg.check()
    b = cfg.prior_box
    k = cfg.wall_sharpness
    return priors.Joint({name: priors.SmoothUniform(-b, b, shape=shape, sharpness=k) for name, shape in cfg.shapes().items()})


def weight_unit(cfg: PolicyConfig, fan_in: int, output: bool = False) -> float:
    """Real weight (or bias) per unit of design parameter in a layer with ``fan_in`` inputs."""
    return (cfg.output_gain if output else cfg.weight_gain) / math.sqrt(fan_in)


def threshold_ft(design: Mapping[str, Any], cfg: PolicyConfig):
    """The gate's altitude: linear in the parameter over the box, held at the range ends outside it.

    Held, so that the soft walls' tails cannot carry the threshold out of
    ``[threshold_low_ft, threshold_high_ft]`` (with the default 500 ft lower end: the residual
    cannot switch itself off, a flat region of the cost that captured MALA's chains).
    """
    lo, hi = cfg.threshold_low_ft, cfg.threshold_high_ft
    b = cfg.prior_box
    t = jnp.clip(design["threshold"], -b, b)
    return lo + (t + b) / (2 * b) * (hi - lo)


def gate(design: Mapping[str, Any], h, cfg: PolicyConfig):
    """How much of the residual acts at altitude ``h``: sigmoid((threshold - h) / width)."""
    return jax.nn.sigmoid((threshold_ft(design, cfg) - h) / cfg.switch_width_ft)


def features(x, mode):
    """The 15 inputs of the residual network."""
    phi, theta = x[IDX["phi"]], x[IDX["theta"]]
    one_hot = jax.nn.one_hot(mode, 3, dtype=x.dtype)
    return jnp.concatenate(
        [
            jnp.stack(
                [
                    (x[IDX["vt"]] - 502.0) / 100.0,
                    x[IDX["alpha"]],
                    x[IDX["beta"]],
                    jnp.sin(phi),
                    jnp.cos(phi),
                    jnp.sin(theta),
                    jnp.cos(theta),
                    x[IDX["p"]],
                    x[IDX["q"]],
                    x[IDX["r"]],
                    (x[IDX["h"]] - 1000.0) / 1000.0,
                    (x[IDX["pow"]] - 50.0) / 50.0,
                ]
            ),
            one_hot,
        ]
    )


def _layer(z, w, b, cfg, output=False):
    scale = weight_unit(cfg, w.shape[0], output)
    return z @ (w * scale) + b * scale


def residual_reference(design: Mapping[str, Any], x, mode, cfg: PolicyConfig):
    """The gated residual added to the GCAS reference ``(Nz, ps, Ny+r, throttle)``."""
    z = features(x, mode)
    z = jnp.tanh(_layer(z, design["w1"], design["b1"], cfg))
    z = jnp.tanh(_layer(z, design["w2"], design["b2"], cfg))
    out = jnp.tanh(_layer(z, design["w3"], design["b3"], cfg, output=True))
    scales = jnp.asarray([cfg.scale_nz, cfg.scale_ps, cfg.scale_ny_r, cfg.scale_throttle], dtype=out.dtype)
    return gate(design, x[IDX["h"]], cfg) * out * scales


def zero_residual_design(cfg: PolicyConfig) -> dict[str, jax.Array]:
    """A design whose residual is exactly zero (the reference GCAS alone): all-zero output layer."""
    return {name: jnp.zeros(shape, jnp.float32) for name, shape in cfg.shapes().items()}
