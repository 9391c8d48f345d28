"""Fusion of the stereo and flow distance estimates, per visual direction.

The paper names "the fusion of optic flow and stereo information" as future work. Both
cues estimate the same wall distances on the same distance bank (eqs. 8 and 12) and give a
confidence per direction, the peak of the averaged tuning curve (``docs/model.md`` §3.3).
:func:`fuse` combines one estimate of each per direction by one of :data:`RULES`:

- ``logmean`` — the confidence-weighted mean in log distance,
  ``exp((c_s log d_s + c_f log d_f) / (c_s + c_f))``;
- ``precision`` — the same with each confidence divided by its cue's tuning variance
  (``sigma_distance^2`` of its parameter object, :class:`layers.StereoParams` and
  :class:`layers.FlowParams`: Table 1's 0.1^2 for stereo, log 2 for flow), the
  maximum-likelihood combination of two Gaussian read-outs;
- ``maxconf`` — the estimate of the more confident cue (stereo on ties);
- ``stereo_first`` — stereo's estimate wherever it has one, flow's elsewhere;
- ``calibrated`` — weights ``c^2 / v``, ``v`` the cue's variance: for stereo ``sigma_s^2``
  plus the known matcher's error (:func:`stereo_log_variance`), for flow ``sigma_f^2``
  (``sigma^2 / c^2`` estimates a Gaussian read-out's variance). A pitch or a mount-height
  error is unknown to the robot and enters no weight.
- ``gated`` — the weights of :func:`gated_weights` (``c^3 / v``, flow's variance
  ``FLOW_VARIANCE_FACTOR sigma_f^2``); where the two readings differ by more than a factor
  ``exp(GATE_LOG)`` the more heavily weighted one alone, else the weighted mean in log
  distance.
- ``reliability`` — each reading weighed by the inverse of the variance its pipeline
  measured in the same frame (:mod:`layers.reliability`, eqs. R1–R5: the spread of its
  samples, the signal's resolution, the speed read-out's spread and, for a known motion,
  the speed's error); where the readings differ by more than ``GATE_SIGMAS`` standard
  deviations of their difference, ``|log d_s - log d_f| > GATE_SIGMAS sqrt(v_s + v_f)``,
  the one of smaller variance alone, else the weighted mean in log distance
  (:func:`reliability_weights`; the default). No constant of it is fitted:
  ``GATE_SIGMAS = 2`` is the two-sided 95 % level of a Gaussian difference.

Whatever the rule, a flow reading of confidence 0 is an upper bound on the distance — the
bank's upper end ("far"), or, in a frame without ground, the floor's visibility limit
(``FlowResult.distance_bounded``: a wall hides the floor that the lowest wall row would
see). The visibility limit assumes the templates' mount height and a level camera, so it
is enforced with a margin: a fused distance beyond ``BOUND_SLACK`` times the bound is
replaced by the bound. Where neither cue has a confidence the fused distance is the
smaller reading (the visibility limit where there is one, else "far"). The fused
confidence is the larger of the two.

:func:`product_readout` is the fusion of the whole population responses, the product of
the two cues' averaged curves over the shared bank, read out like a single curve; it needs
the curves of the reference pipelines (``docs/robustness.md`` compares the rules).

The tuning widths ``sigma_s`` and ``sigma_f`` are the configured ones: each rule reads
them from the cues' parameter objects (:func:`cue_widths`), so ``--set
stereo.sigma_distance=0.2`` moves the stereo template and its weight in the fusion alike.
"""

from __future__ import annotations

import torch
from torch import Tensor

from layers.checks import InputError
from layers.params import FlowParams, StereoParams
from layers.tuning import tuning_readout

__all__ = [
    "DEFAULT_RULE", "GATE_SIGMAS", "MEASURED_RULES", "RULES", "cue_widths", "fuse",
    "gated_weights", "product_readout", "reliability_weights", "stereo_log_variance"
]  # fmt: skip

#: The rules of :func:`fuse`.
RULES: tuple[str, ...] = (
    "logmean", "precision", "maxconf", "stereo_first", "calibrated", "gated", "reliability",
)  # fmt: skip

#: The rules that read the cues' measured variances (``fuse(..., measured=...)``).
MEASURED_RULES: tuple[str, ...] = ("reliability",)

#: The rule of the ``fused`` sensor (``docs/robustness.md``; ``gated`` until 0.2.0).
DEFAULT_RULE = "reliability"

#: :func:`stereo_log_variance`'s factors on the disparity noise's and the step's standard
#: deviations: noise degrades the segmentation beyond its effect on one averaged range, and
#: a step is a bias that averaging does not remove. Fitted with the other constants below
#: on the robustness sweep's poses of seed 0, evaluated on seed 1000 (``docs/robustness.md``).
NOISE_FACTOR, STEP_FACTOR = 16.0, 8.0

#: ``gated``: the power of the confidences in the weights, the factor on flow's tuning
#: variance, and the log ratio beyond which two readings are not averaged.
CONFIDENCE_POWER, FLOW_VARIANCE_FACTOR, GATE_LOG = 3.0, 3.0, 1.0

#: Every rule: a fused distance beyond this many times a flow bound is the bound.
BOUND_SLACK = 2.0

#: ``reliability``: readings further apart than this many standard deviations of their
#: difference are not averaged (the two-sided 95 % level).
GATE_SIGMAS = 2.0

#: ``reliability``: the smallest variance a reading is given, a numerical floor (a log-range
#: standard deviation of 1e-6) so that two noise-free readings weigh alike.
VARIANCE_FLOOR = 1e-12


def stereo_log_variance(
    stereo: Tensor, cos_beta: Tensor, fb: float, sigma_cm: float = 0.0, step_cm: float = 0.0
) -> Tensor:
    """The known matcher's error of a stereo reading, a variance in log range.

    A reading ``R`` along ``beta`` implies the disparity ``d = f b / (R cos beta)``; a
    disparity error ``e`` moves ``log R`` by ``e / d``. With noise of standard deviation
    ``sigma`` and steps ``step`` (image-plane cm) this is
    ``((NOISE_FACTOR sigma)^2 + (STEP_FACTOR step)^2) / d^2``.

    Shape:
        - stereo: ``(..., L)`` cm; cos_beta: ``(L,)``; output: ``(..., L)``

    Example:
        >>> v = stereo_log_variance(torch.tensor([[20.0]]), torch.ones(1), 1.82, 0.0, 0.02)
        >>> round(float(v), 4)  # a 0.02 cm step at d = 0.091 cm
        3.0914
    """
    d = fb / (stereo * cos_beta)
    return ((NOISE_FACTOR * sigma_cm) ** 2 + (STEP_FACTOR * step_cm) ** 2) / (d * d)


def cue_widths(
    stereo: StereoParams | None = None, flow: FlowParams | None = None
) -> tuple[float, float]:
    """The two cues' tuning widths in natural-log units, read from their parameter objects.

    Stereo's is eq. 8's ``sigma_distance``, flow's eq. 12's; a cue given no parameter object
    has Table 1's (:class:`layers.StereoParams`, :class:`layers.FlowParams`).

    Example:
        >>> cue_widths(StereoParams(sigma_distance=0.2))
        (0.2, 0.8325546111576977)
    """
    return (stereo or StereoParams()).sigma_distance, (flow or FlowParams()).sigma_distance


def gated_weights(
    stereo_confidence: Tensor,
    flow_confidence: Tensor,
    *,
    stereo_params: StereoParams | None = None,
    flow_params: FlowParams | None = None,
    stereo_variance: Tensor | float = 0.0,
) -> tuple[Tensor, Tensor]:
    """The ``gated`` rule's weights of the two cues, inverse variances of their readings.

    ``w_s = c_s^P / (sigma_s^2 + v_s)`` and ``w_f = c_f^P / (F sigma_f^2)`` with
    ``P = CONFIDENCE_POWER``, ``F = FLOW_VARIANCE_FACTOR``, the widths ``sigma_s`` and
    ``sigma_f`` of the parameter objects (:func:`cue_widths`) and ``v_s`` the stereo
    matcher's known error (:func:`stereo_log_variance`). A confidence of 0 gives the
    weight 0.

    Shape:
        - confidences: ``(..., L)``; stereo_variance: broadcast to them; outputs: ``(..., L)``

    Example:
        >>> ws, wf = gated_weights(torch.tensor([0.5]), torch.tensor([0.5]))
        >>> round(float(ws), 3), round(float(wf), 4)  # 0.125 / 0.01, 0.125 / (3 log 2)
        (12.5, 0.0601)
        >>> ws, _ = gated_weights(torch.tensor([0.5]), torch.tensor([0.5]),
        ...                       stereo_params=StereoParams(sigma_distance=0.2))
        >>> round(float(ws), 4)  # 0.125 / 0.04
        3.125
    """
    sigma_s, sigma_f = cue_widths(stereo_params, flow_params)
    ws = stereo_confidence**CONFIDENCE_POWER / (sigma_s**2 + stereo_variance)
    wf = flow_confidence**CONFIDENCE_POWER / (FLOW_VARIANCE_FACTOR * sigma_f**2)
    return ws, wf


def reliability_weights(
    stereo_confidence: Tensor, flow_confidence: Tensor, measured: tuple[Tensor, Tensor]
) -> tuple[Tensor, Tensor, Tensor]:
    """The ``reliability`` rule's weights ``1 / v`` of the two cues (0 where a confidence is
    0) and the standard deviation ``sqrt(v_s + v_f)`` of their difference, ``measured`` the
    cues' variances in log range (:attr:`layers.StereoResult.variance`,
    :attr:`layers.FlowResult.variance`), floored at :data:`VARIANCE_FLOOR`.

    Shape:
        - every input and output: ``(..., L)``

    Example:
        >>> ws, wf, sd = reliability_weights(torch.tensor([0.9]), torch.tensor([0.4]),
        ...                                  (torch.tensor([0.01]), torch.tensor([0.03])))
        >>> [round(float(t), 3) for t in (ws, wf, sd)]
        [100.0, 33.333, 0.2]
    """
    vs, vf = (v.clamp(min=VARIANCE_FLOOR) for v in measured)
    ws = torch.where(stereo_confidence > 0, 1.0 / vs, 0.0)
    wf = torch.where(flow_confidence > 0, 1.0 / vf, 0.0)
    return ws, wf, torch.sqrt(vs + vf)


def fuse(
    stereo: Tensor,
    stereo_confidence: Tensor,
    flow: Tensor,
    flow_confidence: Tensor,
    rule: str = DEFAULT_RULE,
    *,
    stereo_params: StereoParams | None = None,
    flow_params: FlowParams | None = None,
    stereo_variance: Tensor | float = 0.0,
    measured: tuple[Tensor, Tensor] | None = None,
) -> tuple[Tensor, Tensor]:
    """Fuse per direction the stereo and flow distances by ``rule`` (module docstring).

    Each direction is fused on its own: a batch gives, row for row, what each row gives
    alone.

    Args:
        stereo: Stereo distances in cm (positive).
        stereo_confidence: Their confidences in ``[0, 1]``.
        flow: Flow distances in cm (positive).
        flow_confidence: Their confidences; 0 marks a reading that is an upper bound.
        rule: One of :data:`RULES`.
        stereo_params: The stereo cue's parameters, whose ``sigma_distance`` is its tuning
            width in the ``precision``, ``calibrated`` and ``gated`` weights (default
            :class:`layers.StereoParams`).
        flow_params: The flow cue's (default :class:`layers.FlowParams`).
        stereo_variance: The known matcher's error in log range (``calibrated`` and
            ``gated``, :func:`stereo_log_variance`; default none).
        measured: ``(stereo, flow)`` variances in log range that the pipelines measured
            (the rules of :data:`MEASURED_RULES`, which require them).

    Returns:
        ``(distances, confidences)``, the inputs' shape and dtype.

    Raises:
        InputError: an unknown rule, or a rule of :data:`MEASURED_RULES` without
            ``measured`` (a ``ValueError``).

    Shape:
        - every input: ``(..., L)``, the same; outputs likewise

    Example:
        >>> d, c = fuse(torch.tensor([10.0, 100.0]), torch.tensor([0.5, 0.0]),
        ...             torch.tensor([40.0, 3.9]), torch.tensor([0.5, 0.0]), "logmean")
        >>> [round(v, 3) for v in d.tolist()], c.tolist()
        ([20.0, 3.9], [0.5, 0.0])
    """
    if rule not in RULES:
        raise InputError(f"rule: expected one of {list(RULES)}, got {rule!r}")
    if rule in MEASURED_RULES and measured is None:
        raise InputError(f"measured: the rule {rule!r} needs the cues' measured variances")
    cs, cf = stereo_confidence, flow_confidence
    sigma_stereo, sigma_flow = cue_widths(stereo_params, flow_params)
    if rule == "stereo_first":
        out = torch.where(cs > 0, stereo, flow)
    elif rule == "maxconf":
        out = torch.where(cs >= cf, stereo, flow)
    else:
        ws, wf = cs, cf
        if rule == "precision":
            ws, wf = cs / sigma_stereo**2, cf / sigma_flow**2
        elif rule == "calibrated":
            ws, wf = cs * cs / (sigma_stereo**2 + stereo_variance), cf * cf / sigma_flow**2
        elif rule == "gated":
            ws, wf = gated_weights(cs, cf, stereo_params=stereo_params, flow_params=flow_params,
                                   stereo_variance=stereo_variance)  # fmt: skip
        elif rule == "reliability":
            assert measured is not None
            ws, wf, spread = reliability_weights(cs, cf, measured)
        total = ws + wf
        safe = torch.where(total > 0, total, 1.0)
        log_s, log_f = torch.log(stereo), torch.log(flow)
        out = torch.exp((ws * log_s + wf * log_f) / safe)
        if rule in ("gated", "reliability"):  # too far apart to both be right: the heavier
            gate = GATE_LOG if rule == "gated" else GATE_SIGMAS * spread
            apart = (log_s - log_f).abs() > gate
            out = torch.where(apart, torch.where(ws >= wf, stereo, flow), out)
        out = torch.where(total > 0, out, torch.minimum(stereo, flow))
        out = torch.where(ws <= 0, flow, torch.where(wf <= 0, stereo, out))  # one cue: as read
    none = (cs <= 0) & (cf <= 0)
    out = torch.where(none, torch.minimum(stereo, flow), out)
    out = torch.where((cf <= 0) & (out > BOUND_SLACK * flow), flow, out)
    return out, torch.maximum(cs, cf)


def product_readout(
    stereo_curves: Tensor,
    flow_curves: Tensor,
    bank: Tensor,
    neighbors: int = 1,
    flow: Tensor | None = None,
    flow_confidence: Tensor | None = None,
) -> Tensor:
    """The product of the two cues' averaged distance curves, read out (``docs/model.md``
    §3.3, log space); where one cue's curve is all zero the other's is read alone, where
    both are the fill value "far" (the bank's upper end) is read. With ``flow`` and
    ``flow_confidence``, zero-confidence flow readings bound the result as in :func:`fuse`.

    Shape:
        - stereo_curves, flow_curves: ``(..., L, K)``; bank: ``(K,)``; flow: ``(..., L)``
        - output: ``(..., L)``
    """

    def log_or_one(c: Tensor) -> Tensor:  # a curve without responses is left out (log 1)
        live = c.amax(-1, keepdim=True) > 0
        return torch.where(live, torch.log(c.clamp_min(1e-300)), 0.0)

    # The product underflows where the curves barely overlap: it is formed in logs and
    # scaled to a peak of 1 (the read-out does not depend on the scale).
    log_prod = log_or_one(stereo_curves) + log_or_one(flow_curves)
    any_live = (stereo_curves.amax(-1, keepdim=True) > 0) | (flow_curves.amax(-1, keepdim=True) > 0)
    curve = torch.where(any_live, torch.exp(log_prod - log_prod.amax(-1, keepdim=True)), 0.0)
    out = tuning_readout(curve, bank, neighbors=neighbors, log_space=True).value
    if flow is not None and flow_confidence is not None:
        out = torch.where((flow_confidence <= 0) & (out > BOUND_SLACK * flow), flow, out)
    return out
