"""The DQN's gradient step: double-DQN targets, Huber loss over the heads, backward, gradient-norm clip, Adam,
soft target update, as one numba-compiled call on flat float32 vectors. DoubleDqnAgent learns through it (the
DQN service online, every trainer in research/); its torch form lives in tests/ only, as the reference it is
checked against (tests/services/dqn/torch_update.py, to float32 rounding: tests/services/dqn/test_learner.py).

Why compiled: at batch 50 an eager torch update spends most of its ~1 ms per step in per-op dispatch, not in the
~15 MFLOP of arithmetic. The matmuls go to the MKL sgemm that torch ships (numpy's BLAS where torch exports none),
its address passed in as an argument, never baked into the code, so that every kernel is cached on disk (numba's
``cache=True``: a later process loads them instead of compiling, deploy/setup-env.sh compiles them once); the
rest are plain loops. The weights and Adam state load from a DoubleDqnAgent and store back into it
(``load_from`` / ``store_into``), so a checkpoint stays the torch .pt the DQN service loads. Argmax ties go to
the first maximal action, as torch's argmax does. Speed: tests/benchmarks/bench_learner.py. Every kernel
compiles with numba's numpy error model: the default (Python's) tests each float division for zero, which kept
the Adam loop from vectorising (227 us against 33 us a step, the same bits).
"""
from __future__ import annotations

import ctypes
import os

import numba as nb
import numpy as np
import torch
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from services.dqn.config import DqnConfig, bootstrap_discount

BETA1, BETA2, ADAM_EPS = 0.9, 0.999, 1e-8
"""torch.optim.Adam's defaults, which the agent uses."""


def _torch_sgemm_address() -> int:
    """The address of the Fortran sgemm_ exported by torch's CPU library (MKL in the PyPI wheels), or 0."""
    try:
        fn = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")).sgemm_
    except (OSError, AttributeError):
        return 0
    return ctypes.cast(fn, ctypes.c_void_p).value or 0


SGEMM = _torch_sgemm_address()
"""sgemm_'s address in this process (0: none; the kernels then take numpy's BLAS), an argument of every kernel."""
HAVE_MKL = SGEMM != 0


@intrinsic
def _call_sgemm(typingctx, address, transa, transb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc):
    """Calls the Fortran ``sgemm_`` at ``address`` (an int64 known at run time only) with 13 pointers."""
    sig = types.void(address, transa, transb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc)

    def codegen(context, builder, signature, args):
        pointer = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [pointer] * 13)
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [builder.inttoptr(x, pointer) for x in args[1:]])
        return context.get_dummy_value()
    return sig, codegen


@nb.njit(cache=True, error_model="numpy")
def _gemm(sgemm, a, ta, b, tb, c):
    """Row-major c = op(a) @ op(b): through column-major sgemm_ at address ``sgemm`` (c^T = op(b)^T op(a)^T),
    or numpy's BLAS where it is 0."""
    if sgemm == 0:  # numpy's BLAS wants contiguous operands
        np.dot(np.ascontiguousarray(a.T if ta else a), np.ascontiguousarray(b.T if tb else b), c)
        return
    m, n = c.shape
    ints = np.empty(6, np.int32)
    ints[0], ints[1], ints[2] = n, m, (a.shape[0] if ta else a.shape[1])
    ints[3], ints[4], ints[5] = b.shape[1], a.shape[1], n
    flags = np.empty(2, np.uint8)
    flags[0], flags[1] = (84 if tb else 78), (84 if ta else 78)  # 'T' / 'N'
    scalars = np.empty(2, np.float32)
    scalars[0], scalars[1] = 1.0, 0.0
    _call_sgemm(sgemm, flags[0:].ctypes.data, flags[1:].ctypes.data, ints[0:].ctypes.data, ints[1:].ctypes.data,
                ints[2:].ctypes.data, scalars[0:].ctypes.data, b.ctypes.data, ints[3:].ctypes.data, a.ctypes.data,
                ints[4:].ctypes.data, scalars[1:].ctypes.data, c.ctypes.data, ints[5:].ctypes.data)


@nb.njit(cache=True, fastmath=True, error_model="numpy")
def _sum_of_squares(v):
    """sum v^2 in float64; fastmath lets the sum vectorise (a sequential sum is ~4 cycles an element)."""
    sq = 0.0
    for k in range(v.size):
        sq += np.float64(v[k]) * v[k]
    return sq


@nb.njit(cache=True, error_model="numpy")
def _forward(sgemm, params, inp, dims, buf):
    """The net on inp [rows, state_dim]; layer outputs (ReLU but the last) one after the other in buf."""
    rows = inp.shape[0]
    po, ao = 0, 0
    n_layers = dims.shape[0] - 1
    for layer in range(n_layers):
        din, dout = dims[layer], dims[layer + 1]
        w = params[po:po + dout * din].reshape((dout, din))
        b = params[po + dout * din:po + dout * din + dout]
        out = buf[ao:ao + rows * dout].reshape((rows, dout))
        _gemm(sgemm, inp, False, w, True, out)
        relu = layer < n_layers - 1
        for i in range(rows):
            for j in range(dout):
                v = out[i, j] + b[j]
                out[i, j] = (v if v > 0 else np.float32(0.0)) if relu else v
        inp = out
        po += dout * din + dout
        ao += rows * dout


@nb.njit(cache=True, error_model="numpy")
def _offsets(dims, layer, rows):
    """Where layer ``layer`` starts in the flat parameters and in an activation buffer of ``rows`` rows."""
    po, ao = 0, 0
    for ll in range(layer):
        po += dims[ll + 1] * dims[ll] + dims[ll + 1]
        ao += rows * dims[ll + 1]
    return po, ao


@nb.njit(cache=True, error_model="numpy")
def _head_huber(q, tq, B, i, lo, hi, row, r_i, d_i, gamma32, inv_b):
    """One sample's and head's double-DQN target and Huber term: (its share of the loss, the gradient of the loss
    at the chosen action's Q). q's rows B.. are the next states'; the current net picks the next action (strict >:
    ties go to the first maximal one, as torch.argmax), the target net values it."""
    best, best_q = lo, q[B + i, lo]
    for j in range(lo + 1, hi):
        if q[B + i, j] > best_q:
            best, best_q = j, q[B + i, j]
    y = r_i + gamma32 * (np.float32(1.0) - d_i) * tq[i, best]
    e = q[i, row] - y
    if abs(e) < 1.0:
        return 0.5 * e * e / B, e * inv_b
    return (abs(e) - 0.5) / B, (np.float32(1.0) if e > 0 else np.float32(-1.0)) * inv_b


@nb.njit(cache=True, error_model="numpy")
def _loss_and_head_grads(sgemm, P, G, dims, head_starts, a, r, d, acts, tacts, dh, gamma, dueling, gout):
    """Double-DQN targets, the Huber loss summed over the heads, the heads' gradients and the gradient dh
    [B, width] at the last hidden layer. Plain heads: one nonzero output gradient per head and sample. Dueling
    heads (``dueling``: the outputs are the heads' advantages and the shared value, its last column): the chosen
    Q's gradient g reaches every advantage of its head as g (1[k = a] - 1 / n) and the value as g, collected in
    ``gout`` [B, n_out]; the last layer's gradients and dh are then two products with it."""
    B = a.shape[0]
    n_layers = dims.shape[0] - 1
    n_heads = head_starts.shape[0] - 1
    o_w, o_a = _offsets(dims, n_layers - 1, 2 * B)
    o_ta = _offsets(dims, n_layers - 1, B)[1]
    hid, n_out = dims[n_layers - 1], dims[n_layers]
    q = acts[o_a:o_a + 2 * B * n_out].reshape((2 * B, n_out))  # rows B.. : the next states
    tq = tacts[o_ta:o_ta + B * n_out].reshape((B, n_out))
    h_last = acts[o_a - 2 * B * hid:o_a].reshape((2 * B, hid))
    w_head = P[o_w:o_w + n_out * hid].reshape((n_out, hid))
    gw_head = G[o_w:o_w + n_out * hid].reshape((n_out, hid))
    gb_head = G[o_w + n_out * hid:o_w + n_out * hid + n_out]
    dh[:] = 0.0
    gout[:] = 0.0
    loss = 0.0
    gamma32 = np.float32(gamma)
    inv_b = np.float32(1.0) / np.float32(B)
    for i in range(B):
        for hd in range(n_heads):
            lo, hi = head_starts[hd], head_starts[hd + 1]
            row = lo + a[i, hd]
            term, g = _head_huber(q, tq, B, i, lo, hi, row, r[i], d[i], gamma32, inv_b)
            loss += term
            if dueling:
                share = g / np.float32(hi - lo)
                for k in range(lo, hi):
                    gout[i, k] -= share
                gout[i, row] += g
                gout[i, n_out - 1] += g
                continue
            gb_head[row] += g
            for k in range(hid):
                gw_head[row, k] += g * h_last[i, k]
                dh[i, k] += g * w_head[row, k]
    if dueling:
        _gemm(sgemm, gout, True, h_last[:B], False, gw_head)
        for i in range(B):
            for k in range(n_out):
                gb_head[k] += gout[i, k]
        _gemm(sgemm, gout, False, w_head, False, dh)
    return loss


@nb.njit(cache=True, error_model="numpy")
def _dueling_combine(out, head_starts):
    """In place, the dueling heads' Q values from the last layer's raw outputs [rows, n_out]: the advantages of
    each head, then the shared value in the last column; Q_j = (A_j + V) - mean of the head's A."""
    rows, n_out = out.shape
    for i in range(rows):
        v = out[i, n_out - 1]
        for hd in range(head_starts.shape[0] - 1):
            lo, hi = head_starts[hd], head_starts[hd + 1]
            total = np.float32(0.0)
            for j in range(lo, hi):
                total += out[i, j]
            mean = total / np.float32(hi - lo)
            for j in range(lo, hi):
                out[i, j] = (out[i, j] + v) - mean


@nb.njit(cache=True, error_model="numpy")
def _backward_trunk(sgemm, P, G, dims, s, acts, grads, dh):
    """From dh at the last hidden layer down to the first layer's weight gradient."""
    B = s.shape[0]
    go = 0
    for layer in range(dims.shape[0] - 3, -1, -1):
        din, dout = dims[layer], dims[layer + 1]
        po, ao = _offsets(dims, layer, 2 * B)
        h_out = acts[ao:ao + 2 * B * dout].reshape((2 * B, dout))[:B]
        h_in = acts[ao - 2 * B * din:ao].reshape((2 * B, din))[:B] if layer > 0 else s
        gw = G[po:po + dout * din].reshape((dout, din))
        gb = G[po + dout * din:po + dout * din + dout]
        for i in range(B):
            for j in range(dout):
                if h_out[i, j] <= 0:
                    dh[i, j] = 0.0
                gb[j] += dh[i, j]
        _gemm(sgemm, dh, True, h_in, False, gw)
        if layer > 0:
            go += B * dout
            dprev = grads[go:go + B * din].reshape((B, din))
            _gemm(sgemm, dh, False, P[po:po + dout * din].reshape((dout, din)), False, dprev)
            dh = dprev


@nb.njit(cache=True, error_model="numpy")
def _clip_adam_soft(P, T, G, M, V, lr, t, max_norm, tau, soft):
    """Gradient-norm clip (clip_grad_norm_), Adam (torch's fused formula), soft target update (lerp)."""
    coef = np.float32(1.0)
    if max_norm > 0:
        coef = np.float32(min(max_norm / (np.sqrt(_sum_of_squares(G)) + 1e-6), 1.0))
    step_size = np.float32(lr / (1.0 - BETA1 ** t))
    bc2_sqrt = np.float32(np.sqrt(1.0 - BETA2 ** t))
    b1, b2, eps, tau32 = np.float32(1.0 - BETA1), np.float32(BETA2), np.float32(ADAM_EPS), np.float32(tau)
    one_b2 = np.float32(1.0 - BETA2)
    for k in range(G.size):
        g = G[k] * coef
        G[k] = g
        m = M[k] + b1 * (g - M[k])
        v = V[k] * b2 + one_b2 * g * g
        M[k], V[k] = m, v
        p = P[k] - step_size * m / (np.sqrt(v) / bc2_sqrt + eps)
        P[k] = p
        if soft:
            T[k] = T[k] + tau32 * (p - T[k])


@nb.njit(cache=True, error_model="numpy")
def _gather(states, actions, rewards, next_states, dones, idx, x, a, r, d):
    """The minibatch of replay rows idx into the step's inputs: x = [states; next states], a, r, d."""
    B = idx.shape[0]
    for i in range(B):
        k = idx[i]
        x[i] = states[k]
        x[B + i] = next_states[k]
        a[i] = actions[k]
        r[i], d[i] = rewards[k], dones[k]


@nb.njit(cache=True, error_model="numpy")
def _fused_step(sgemm, P, T, G, M, V, dims, head_starts, x, a, r, d, acts, tacts, grads, gamma, lr, t, max_norm, tau, soft,
                dueling, gout):
    """One update in place on the flat parameters P, target T, gradient G, Adam moments M, V.
    dims: [state_dim, hidden..., sum of head sizes]; head_starts: first output column of each head (+ end).
    x [2B, state_dim]: the batch's states, then its next states; acts / tacts / grads: flat workspaces of the
    activations of the current net on x, of the target net on the next states, and of the backward pass.
    ``dueling``: the last layer's outputs are the heads' advantages and the shared value (its last column),
    ``gout`` [B, n_out] the workspace of their gradients. Returns the Huber loss summed over the heads."""
    B = a.shape[0]
    s, s2 = x[:B], x[B:]
    G[:] = 0.0
    _forward(sgemm, P, x, dims, acts)  # the current net on the batch and the next states in one pass
    _forward(sgemm, T, s2, dims, tacts)
    dh = grads[:B * dims[-2]].reshape((B, dims[-2]))
    if dueling:
        n_layers, n_out = dims.shape[0] - 1, dims[-1]
        o_a = _offsets(dims, n_layers - 1, 2 * B)[1]
        _dueling_combine(acts[o_a:o_a + 2 * B * n_out].reshape((2 * B, n_out)), head_starts)
        o_ta = _offsets(dims, n_layers - 1, B)[1]
        _dueling_combine(tacts[o_ta:o_ta + B * n_out].reshape((B, n_out)), head_starts)
    loss = _loss_and_head_grads(sgemm, P, G, dims, head_starts, a, r, d, acts, tacts, dh, gamma, dueling, gout)
    _backward_trunk(sgemm, P, G, dims, s, acts, grads, dh)
    _clip_adam_soft(P, T, G, M, V, lr, t, max_norm, tau, soft)
    return loss


class FusedLearner:
    """DoubleDqnAgent's update on flat float32 vectors, one compiled call per gradient step.

    ``learner = FusedLearner.from_agent(agent)``; ``learner.step(agent.memory.sample(n))`` per step;
    ``learner.store_into(agent)`` before the agent saves, acts or is compared (its nets, Adam state and
    update count become the learner's); ``learner.load_from(agent)`` after the agent changed them."""

    def __init__(self, state_dim: int, n_actions: tuple[int, ...], config: DqnConfig = DqnConfig()):
        self.state_dim, self.n_actions, self.config = state_dim, tuple(n_actions), config
        if not config.hidden_sizes:
            raise ValueError("the fused learner needs at least one hidden layer")
        widths = (state_dim, *config.hidden_sizes)
        n_out = sum(self.n_actions) + (1 if config.dueling else 0)
        self.dims = np.array([*widths, n_out], np.int64)
        self.head_starts = np.cumsum([0, *self.n_actions]).astype(np.int64)
        # flat layout: W, b of each trunk layer, then the heads' weights stacked [sum n_actions, width] (dueling:
        # the value layer's row after them), then their biases; _slices maps each of the agent's parameters (its
        # parameters() order: trunk, heads, value) to its place
        self._slices, o = [], 0
        for din, dout in zip(widths[:-1], widths[1:]):
            self._slices += [(o, (dout, din)), (o + dout * din, (dout,))]
            o += dout * din + dout
        hid = widths[-1]
        for start, n in zip(self.head_starts[:-1], self.n_actions):
            self._slices += [(o + int(start) * hid, (n, hid)), (o + n_out * hid + int(start), (n,))]
        if config.dueling:
            self._slices += [(o + (n_out - 1) * hid, (1, hid)), (o + n_out * hid + n_out - 1, (1,))]
        self.size = o + n_out * hid + n_out
        self.params, self.target, self.grad, self.exp_avg, self.exp_avg_sq = (np.zeros(self.size, np.float32)
                                                                            for _ in range(5))
        self.adam_steps = 0
        self.updates = 0
        self.last_loss = float("nan")
        self._workspace_batch = -1

    def compile(self) -> None:
        """Compiles the step's kernels now, or loads them from numba's cache (a later process): one step of a
        scratch learner of the same layout on two zero rows of a scratch replay, so this learner's state stays
        as it is. Every layout compiles the same kernels (the sizes are values, not types)."""
        from services.dqn.agent import ReplayMemory  # the agent imports this module on its first learning step

        memory = ReplayMemory(2, self.state_dim, len(self.n_actions), seed=0)
        for _ in range(2):
            memory.add(np.zeros(self.state_dim), np.zeros(len(self.n_actions), np.int64), 0.0, np.zeros(self.state_dim),
                       False)
        FusedLearner(self.state_dim, self.n_actions, self.config).step_on_replay(memory, np.arange(2))

    @classmethod
    def from_agent(cls, agent) -> FusedLearner:
        learner = cls(agent.state_dim, agent.n_actions, agent.config)
        learner.load_from(agent)
        return learner

    def _views(self, flat: np.ndarray) -> list[np.ndarray]:
        return [flat[o:o + int(np.prod(shape))].reshape(shape) for o, shape in self._slices]

    def load_from(self, agent) -> None:
        """Takes the agent's current and target nets, Adam moments and step, and update count."""
        state = agent.optimizer.state
        steps = {int(state[p]["step"]) for p in agent.current_params if p in state}
        if len(steps) > 1:
            raise ValueError(f"the agent's Adam steps differ between parameters: {sorted(steps)}")
        self.adam_steps = steps.pop() if steps else 0
        with torch.no_grad():
            for view, p in zip(self._views(self.params), agent.current_params):
                view[...] = p.detach().numpy()
            for view, t in zip(self._views(self.target), agent.target_params):
                view[...] = t.detach().numpy()
            for key, flat in (("exp_avg", self.exp_avg), ("exp_avg_sq", self.exp_avg_sq)):
                for view, p in zip(self._views(flat), agent.current_params):
                    view[...] = state[p][key].numpy() if p in state else 0.0
        self.updates = agent.updates

    def share_nets_with(self, agent) -> None:
        """Re-points the agent's current and target nets at this learner's flat vectors (torch views of the
        same memory): each step then updates the weights the agent acts with, and no copy is made."""
        with torch.no_grad():
            for flat, params in ((self.params, agent.current_params), (self.target, agent.target_params)):
                for view, p in zip(self._views(flat), params):
                    p.data = torch.from_numpy(view)

    def store_into(self, agent) -> None:
        """Writes the nets, Adam moments and step, and update count into the agent (for saving, acting)."""
        state = agent.optimizer.state
        with torch.no_grad():
            for flat, params in ((self.params, agent.current_params), (self.target, agent.target_params)):
                for view, p in zip(self._views(flat), params):
                    if p.data_ptr() != view.ctypes.data:  # not shared (share_nets_with): copy
                        p.copy_(torch.from_numpy(view))
            for p, m, v in zip(agent.current_params, self._views(self.exp_avg), self._views(self.exp_avg_sq)):
                if self.adam_steps == 0 and p not in state:
                    continue
                s = state[p]
                s["step"] = torch.tensor(float(self.adam_steps), dtype=torch.float32)
                s["exp_avg"] = torch.from_numpy(m.copy())
                s["exp_avg_sq"] = torch.from_numpy(v.copy())
        for group in agent.optimizer.param_groups:
            group["lr"] = self.lr(getattr(agent, "steps", 0))
        agent.updates = self.updates
        agent.last_loss = self.last_loss

    def lr(self, env_steps: int = 0) -> float:
        """The step size at ``env_steps`` stored transitions (the agent's ``lr_decay_steps`` schedule)."""
        c = self.config
        if c.lr_decay_steps > 0:
            return c.learning_rate * max(0.0, 1.0 - env_steps / c.lr_decay_steps)
        return c.learning_rate

    def _workspaces(self, batch: int) -> None:
        if batch != self._workspace_batch:
            widths = self.dims[1:]
            self._x = np.zeros((2 * batch, self.state_dim), np.float32)
            self._a = np.zeros((batch, len(self.n_actions)), np.int64)
            self._r, self._d = np.zeros(batch, np.float32), np.zeros(batch, np.float32)
            self._acts = np.zeros(int(2 * batch * widths.sum()), np.float32)
            self._tacts = np.zeros(int(batch * widths.sum()), np.float32)
            self._grads = np.zeros(int(batch * widths[:-1].sum()) + 1, np.float32)
            self._gout = np.zeros((batch, int(widths[-1])), np.float32)
            self._workspace_batch = batch

    def step(self, batch, env_steps: int = 0) -> float:
        """One gradient step on ``batch`` = (states, actions [n, heads], rewards, next states, dones), torch
        tensors (as ReplayMemory.sample gives) or arrays; ``env_steps``: the agent's ``steps``, for the
        step-size schedule. Returns the Huber loss summed over the heads."""
        s, a, r, s2, d = (x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x) for x in batch)
        self._workspaces(len(s))
        n = len(s)
        self._x[:n], self._x[n:] = s, s2
        self._a[...], self._r[...], self._d[...] = a, r, d
        return self._step(env_steps)

    def step_on_replay(self, memory, idx: np.ndarray, env_steps: int = 0) -> float:
        """``step`` on the rows ``idx`` of a ReplayMemory, gathered straight into the step's inputs (the same
        minibatch as ``memory.sample`` draws for those indices, without its copies)."""
        self._workspaces(len(idx))
        _gather(memory.states, memory.actions, memory.rewards, memory.next_states, memory.dones, idx,
                self._x, self._a, self._r, self._d)
        return self._step(env_steps)

    def _step(self, env_steps: int) -> float:
        c = self.config
        self.adam_steps += 1
        self.updates += 1
        loss = _fused_step(SGEMM, self.params, self.target, self.grad, self.exp_avg, self.exp_avg_sq, self.dims,
                           self.head_starts, self._x, self._a, self._r, self._d, self._acts, self._tacts, self._grads,
                           bootstrap_discount(c), self.lr(env_steps), self.adam_steps, c.max_grad_norm, c.tau,
                           self.updates % c.target_update_every == 0, c.dueling, self._gout)
        self.last_loss = float(loss)
        return self.last_loss


class FusedUpdate:
    """The learner as an agent's gradient step (DoubleDqnAgent.learn_sampled). The agent's nets share the
    learner's memory (``share_nets_with``), so the agent acts on each step's weights at once without a copy;
    ``sync`` writes the rest (Adam state, counts) back before the agent is saved."""

    def __init__(self, agent):
        self.agent, self.learner = agent, FusedLearner.from_agent(agent)
        self.learner.share_nets_with(agent)

    def __call__(self, memory, batch_size: int) -> float:
        loss = self.learner.step_on_replay(memory, memory.sample_indices(batch_size), self.agent.steps)
        self.agent.updates, self.agent.last_loss = self.learner.updates, loss
        return loss

    def sync(self) -> None:
        self.learner.store_into(self.agent)
