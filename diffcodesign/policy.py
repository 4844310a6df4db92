"""The neural controller's specification, parameter counts and the two fairness protocols."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

STATE_FEATURES = 7  # q1, q2, V qd1, V qd2, P (x*-p)_x, P (x*-p)_y, P ||x*-p||
MORPHOLOGY_FEATURES = 2  # L l1, L l2 (co-design only)
NUM_FEATURES = STATE_FEATURES + MORPHOLOGY_FEATURES
# feature scales (kernels.mlp.store_features and policy_features read these): O(1) inputs
POSITION_SCALE = 4.0  # P, 1/m: target-relative features divided by 0.25 m
VELOCITY_SCALE = 0.1  # V, s/rad
LENGTH_SCALE = 4.0  # L, 1/m
N_OUTPUTS = 2
PACKED_WIDTH = 8  # output units per vector load in the kernels' packed weights (1.7x over 4 on the CPU)
PROTOCOLS = ("equal-width", "equal-params")


def parameter_count(n_inputs: int, hidden: tuple[int, ...], n_outputs: int = N_OUTPUTS) -> int:
    """Weights + biases of a fully connected MLP."""
    sizes = (n_inputs, *hidden, n_outputs)
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """MLP n_inputs -> hidden[0] -> hidden[1] -> 2, tanh hidden units, torques = limit * tanh(z).

    Flat parameter layout: W1 (h1 x n_in, row-major), b1, W2 (h2 x h1), b2, W3 (2 x h2), b3.
    """

    n_inputs: int = STATE_FEATURES
    hidden: tuple[int, int] = (32, 32)

    def __post_init__(self):
        if self.n_inputs not in (STATE_FEATURES, STATE_FEATURES + MORPHOLOGY_FEATURES):
            raise ValueError(f"n_inputs={self.n_inputs!r} must be {STATE_FEATURES} (control) or "
                             f"{STATE_FEATURES + MORPHOLOGY_FEATURES} (co-design)")
        hidden = tuple(int(h) for h in self.hidden)
        if len(hidden) != 2 or any(not 1 <= h <= 256 for h in hidden):
            raise ValueError(f"hidden={self.hidden!r} must be two layer widths in [1, 256]")
        object.__setattr__(self, "hidden", hidden)

    @property
    def n_params(self) -> int:
        return parameter_count(self.n_inputs, self.hidden)

    def layer_shapes(self) -> list[tuple[int, int]]:
        sizes = (self.n_inputs, *self.hidden, N_OUTPUTS)
        return [(b, a) for a, b in zip(sizes[:-1], sizes[1:])]

    def init_std(self, output_gain: float = 0.1) -> np.ndarray:
        """Per-parameter std of the documented initialisation: Glorot-normal weights, zero biases,
        output layer scaled by output_gain so initial torques are small."""
        std = []
        shapes = self.layer_shapes()
        for k, (fan_out, fan_in) in enumerate(shapes):
            s = math.sqrt(2.0 / (fan_in + fan_out)) * (output_gain if k == len(shapes) - 1 else 1.0)
            std += [s] * (fan_out * fan_in) + [0.0] * fan_out
        return np.array(std)

    def init(self, rng: np.random.Generator, n: int = 1) -> np.ndarray:
        """(n, n_params) draws of the initialisation."""
        return rng.standard_normal((n, self.n_params)) * self.init_std()

    def packed_offsets(self) -> dict:
        """Sizes and block offsets of the packed layout the kernels read (kernels.mlp.PolicyLayout):
        W1^T blocks [input][output block] from block 0, b1 blocks at o_b1, W2^T blocks at o_w2, b2
        blocks at o_b2, one block per second hidden unit (W3[0, i], W3[1, i], 0, ...) at o_w3 and
        (b3[0], b3[1], 0, ...) at o_b3; n_blocks in all."""
        n_in, (h1, h2) = self.n_inputs, self.hidden
        nb1, nb2 = -(-h1 // PACKED_WIDTH), -(-h2 // PACKED_WIDTH)
        o_b1 = n_in * nb1
        o_w2 = o_b1 + nb1
        o_b2 = o_w2 + h1 * nb2
        o_w3 = o_b2 + nb2
        o_b3 = o_w3 + h2
        return {"n_in": n_in, "h1": h1, "h2": h2, "nb1": nb1, "nb2": nb2, "o_b1": o_b1, "o_w2": o_w2, "o_b2": o_b2,
                "o_w3": o_w3, "o_b3": o_b3}

    def packed_index(self) -> np.ndarray:
        """(n_blocks, PACKED_WIDTH) indices into the flat layout (-1: zero padding), block by block
        in the order of packed_offsets(): each block holds PACKED_WIDTH output units of one input
        (the same sums in the same order as the flat formula)."""
        n_in, (h1, h2) = self.n_inputs, self.hidden
        width = PACKED_WIDTH
        f_b1 = h1 * n_in  # offsets in the flat layout
        f_w2 = f_b1 + h1
        f_b2 = f_w2 + h2 * h1
        f_w3 = f_b2 + h2
        f_b3 = f_w3 + N_OUTPUTS * h2

        def dense(w_off, b_off, fan_in, fan_out):
            units = np.arange(-(-fan_out // width) * width).reshape(-1, width)
            valid = units < fan_out
            w = [np.where(valid, w_off + units * fan_in + i, -1) for i in range(fan_in)]
            return w + [np.where(valid, b_off + units, -1)]

        pad = [-1] * (width - N_OUTPUTS)
        out = [np.concatenate(dense(0, f_b1, n_in, h1)), np.concatenate(dense(f_w2, f_b2, h1, h2))]
        out += [np.array([[f_w3 + i, f_w3 + h2 + i, *pad] for i in range(h2)] + [[f_b3, f_b3 + 1, *pad]])]
        index = np.concatenate(out).astype(np.int32)
        assert len(index) == self.packed_offsets()["o_b3"] + 1  # the two descriptions agree
        return index

    @staticmethod
    def for_condition(condition: str, protocol: str = "equal-width", hidden: tuple[int, int] = (32, 32)) -> "PolicySpec":
        """The policy of a condition under a fairness protocol, relative to control-only's `hidden`."""
        if condition not in ("control", "codesign"):
            raise ValueError(f"condition={condition!r} is unknown; allowed: ['codesign', 'control']")
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol={protocol!r} is unknown; allowed: {list(PROTOCOLS)}")
        if condition == "control":
            return PolicySpec(STATE_FEATURES, hidden)
        n_in = STATE_FEATURES + MORPHOLOGY_FEATURES
        if protocol == "equal-width":
            return PolicySpec(n_in, hidden)
        width = equal_params_width(hidden)
        return PolicySpec(n_in, (width, width))


def equal_params_width(hidden: tuple[int, int] = (32, 32)) -> int:
    """Largest width H with 9->H->H->2 no larger than control-only's 7->hidden->2 (paper, generalised).

    Two equal hidden layers: count(H) = H^2 + (9 + 1 + 1 + 2) H + 2 = H^2 + 13 H + 2.
    """
    budget = parameter_count(STATE_FEATURES, tuple(hidden))
    n_in = STATE_FEATURES + MORPHOLOGY_FEATURES
    width = 1
    while parameter_count(n_in, (width + 1, width + 1)) <= budget:
        width += 1
    return width


def fairness_report(hidden: tuple[int, int] = (32, 32)) -> dict:
    """Parameter counts of control-only and of co-design under both protocols."""
    width = equal_params_width(hidden)
    return {
        "control": parameter_count(STATE_FEATURES, hidden),
        "codesign_equal_width": parameter_count(STATE_FEATURES + MORPHOLOGY_FEATURES, hidden),
        "codesign_equal_params": parameter_count(STATE_FEATURES + MORPHOLOGY_FEATURES, (width, width)),
        "equal_params_width": width,
    }


# ---- NumPy mirror of the kernels' policy (used by the MuJoCo replay; tested equal to the kernels) ----
def policy_features(q, qd, ee, target, link_lengths) -> np.ndarray:
    """The NUM_FEATURES features of kernels.mlp.store_features (the first 7 feed control-only policies)."""
    e = (np.asarray(target, float) - np.asarray(ee, float)) * POSITION_SCALE
    return np.array([q[0], q[1], VELOCITY_SCALE * qd[0], VELOCITY_SCALE * qd[1], e[0], e[1], math.sqrt(e @ e + 1e-8),
                     LENGTH_SCALE * link_lengths[0], LENGTH_SCALE * link_lengths[1]])


def mlp_forward(spec: PolicySpec, params: np.ndarray, features: np.ndarray, torque_limits) -> np.ndarray:
    """Torques (2,) of the MLP with flat parameters `params` (the PolicySpec layout)."""
    x = np.asarray(features, float)[: spec.n_inputs]
    i = 0
    for fan_out, fan_in in spec.layer_shapes():
        w = params[i:i + fan_out * fan_in].reshape(fan_out, fan_in)
        i += fan_out * fan_in
        x = np.tanh(w @ x + params[i:i + fan_out])
        i += fan_out
    return np.asarray(torque_limits, float) * x


# The same two on N worlds at once (the MuJoCo replay of a unit steps its designs in lockstep).
# Written apart from the one-world versions, which the MuJoCo C baseline calls at every step
# and which must stay as cheap; np.matmul over the batch gives the bits of `@` on each world
# (tests/test_replay.py holds the pairs equal bit for bit).
def policy_features_batch(q, qd, ee, target, link_lengths, dtype=np.float64) -> np.ndarray:
    """policy_features of N worlds: arguments (N, 2) -> (N, NUM_FEATURES), computed in dtype."""
    q, qd, lengths = (np.asarray(a, dtype) for a in (q, qd, link_lengths))
    e = (np.asarray(target, dtype) - np.asarray(ee, dtype)) * dtype(POSITION_SCALE)
    distance = np.sqrt(np.matmul(e[:, None, :], e[:, :, None])[:, 0, 0] + dtype(1e-8))
    v, s = dtype(VELOCITY_SCALE), dtype(LENGTH_SCALE)
    return np.stack([q[:, 0], q[:, 1], v * qd[:, 0], v * qd[:, 1], e[:, 0], e[:, 1], distance, s * lengths[:, 0],
                     s * lengths[:, 1]], axis=1)


def mlp_forward_batch(spec: PolicySpec, params: np.ndarray, features: np.ndarray, torque_limits,
                      dtype=np.float64) -> np.ndarray:
    """mlp_forward of N worlds, each with its own weights: params (N, n_params), features (N, F),
    torque_limits (N, 2) -> torques (N, 2), computed in dtype."""
    params = np.asarray(params, dtype)
    x = np.asarray(features, dtype)[:, : spec.n_inputs]
    i = 0
    for fan_out, fan_in in spec.layer_shapes():
        w = params[:, i:i + fan_out * fan_in].reshape(-1, fan_out, fan_in)
        i += fan_out * fan_in
        x = np.tanh(np.matmul(w, x[:, :, None])[:, :, 0] + params[:, i:i + fan_out])
        i += fan_out
    return np.asarray(torque_limits, dtype) * x
