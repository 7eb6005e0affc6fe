"""Reverse-mode gradients of control steps through body, contacts and water, bridged to torch.

A control step maps (state, control, parameters) to the next state through ``steps`` simulation steps.
``ControlStep`` is a ``torch.autograd.Function`` around it: forward runs the fast kernels and keeps its inputs
(the state at the control-step boundary: checkpointing, memory O(H · state)), the body states of the window's
simulation steps and, with a water grid, its surface and velocities at the fluid-refresh steps, the only water
slots the reverse pass reads (``DiffStepper.capture_window``: ~6 kB per env, ~19 kB more with the 32² grid; all
the grid's slots would cost ~300 kB). Backward restores them and, step by step in reverse, recomputes the step's
body intermediates and runs the adjoints of the differentiable kernels (one kernel per stage, one loop per tree
level; up to ``dynamics.SERIAL_LEVEL_MAX_ENVS`` envs on the CPU these loops run on the calling thread).
Chaining ``ControlStep`` over H steps is a differentiable rollout; torch's autograd takes care of the time axis
across control steps.

Known non-differentiable points (the gradient is that of one side): a joint entering its limit, the floor
contact's normal force reaching zero at separation, a self-collision sphere pair starting to touch, a box face's
drag switching on or off as its normal velocity relative to the water changes sign, a PD target reaching its
joint limit (the env clamps it), and the clamps of the submerged fractions when a box fully enters or leaves
the water (smoothed over 1 mm).
"""
import numpy as np
import taichi as ti
import torch

from .dynamics import Simulator


def _water_fields(sim: Simulator):
    w = sim.fluid
    if w is None or not w.has_grid:
        return []
    return [w.eta, w.u, w.v, w.disp_in]


@ti.func
def _slot_index(field: ti.template(), k, I):
    return ti.Vector([k] + [I[d] for d in ti.static(range(len(field.shape) - 1))])


@ti.kernel
def _write_slot(field: ti.template(), k: ti.i32, src: ti.types.ndarray()):
    """field[k] = src (src: one slot of the field, e.g. (N, nq) of q)."""
    for I in ti.grouped(src):
        field[_slot_index(field, k, I)] = src[I]


@ti.kernel
def _read_slot(field: ti.template(), k: ti.i32, out: ti.types.ndarray()):
    """out = field[k] (out: one slot of the field)."""
    for I in ti.grouped(out):
        out[I] = field[_slot_index(field, k, I)]


class DiffStepper:
    """Differentiable control steps of one ``Simulator`` built with ``requires_grad=True``.

    State tensors: q (N, nq), qd (N, nv) and, with a water grid, eta (N, R, R), u (N, R+1, R), v (N, R, R+1),
    disp_in (N, R, R). Control: tau (N, nj) [N·m], target (N, nj) [rad]. Parameters: mass_scale (), max_torque
    (nj,) [N·m] and drag () (the water's drag coefficient, ``WaterGrid.drag``; ignored without water).
    """

    def __init__(self, sim: Simulator):
        if not sim.requires_grad:
            raise ValueError("DiffStepper needs a Simulator built with requires_grad=True")
        self.sim = sim
        self.steps = sim.T - 1
        self.water_fields = _water_fields(sim)
        self.water_substeps = sim.fluid.S if self.water_fields else 1
        self.dtype = torch.float64 if sim.q.dtype == ti.f64 else torch.float32

    # ------------------------------------------------------------------ host <-> fields (one slot per launch)
    def _set_slot(self, field, k, value: torch.Tensor):
        _write_slot(field, k, value.detach().cpu().to(self.dtype).contiguous())

    def _get_slot(self, field, k) -> torch.Tensor:
        out = torch.empty(field.shape[1:], dtype=self.dtype)
        _read_slot(field, k, out)
        return out

    def load(self, state, control, params) -> None:
        """Write state tensors into slot 0, the control and the parameters into the fields."""
        sim = self.sim
        q, qd, *water = state
        self._set_slot(sim.q, 0, q)
        self._set_slot(sim.qd, 0, qd)
        for f, x in zip(self.water_fields, water):
            self._set_slot(f, 0, x)
        self._load_control(control, params)

    def _load_control(self, control, params) -> None:
        sim = self.sim
        tau, target = control
        sim.tau.from_numpy(tau.detach().cpu().numpy())
        sim.target.from_numpy(target.detach().cpu().numpy())
        mass_scale, max_torque, drag = params
        sim.model.mass_scale[None] = float(mass_scale)
        if sim.fluid is not None:
            sim.fluid.drag[None] = float(drag)
        mt = sim.model.max_torque.to_numpy()
        mt[1:] = max_torque.detach().cpu().numpy()
        sim.model.max_torque.from_numpy(mt)

    def read_output(self):
        """State of the last slot and the body poses there: (q, qd, *water, pw (N, nb, 3), Rw (N, nb, 3, 3))."""
        sim, T = self.sim, self.steps
        out = [self._get_slot(sim.q, T), self._get_slot(sim.qd, T)]
        out += [self._get_slot(f, T * self.water_substeps) for f in self.water_fields]
        self.sim.k_kinematics(T)
        out += [torch.from_numpy(sim.pw.to_numpy()), torch.from_numpy(sim.Rw.to_numpy())]
        return out

    def forward(self, state, control, params):
        """Run one control step (fast kernels); returns the output tensors (see ``read_output``)."""
        self.load(state, control, params)
        self.sim.steps(0, self.steps)
        return self.read_output()

    def _water_refresh_slots(self) -> list[int]:
        """Internal water slots of the fluid-refresh steps after step 0, whose surface and velocities the
        reverse pass reads (the water adjoints themselves are linear and read no values)."""
        fluid = self.sim.fluid
        return [t * fluid.S for t in range(fluid.refresh_every, self.steps, fluid.refresh_every)]

    def capture_window(self) -> list[torch.Tensor]:
        """After ``forward``: what ``backward`` needs of the window's slots so it need not rerun them, as tensors
        [q (T+1, N, nq), qd (T+1, N, nv), fluid force and torque (R, N, nb, 3) at the R fluid-refresh steps
        whose value later steps hold] and, with a water grid, eta, u, v at the refresh steps after step 0
        (e.g. (1, N, R, R), (1, N, R+1, R), (1, N, R, R+1): the other water slots are never read backward)."""
        sim = self.sim
        window = [torch.from_numpy(sim.q.to_numpy()), torch.from_numpy(sim.qd.to_numpy())]
        if sim.refresh_every > 1:
            window += [torch.from_numpy(f.to_numpy()[0:self.steps:sim.refresh_every])
                       for f in (sim.fluid_f, sim.fluid_t)]
        if self.water_fields:
            slots = self._water_refresh_slots()
            for f in self.water_fields[:3]:
                saved = torch.empty((len(slots),) + f.shape[1:], dtype=self.dtype)
                for i, k in enumerate(slots):
                    _read_slot(f, k, saved[i])     # in place: a large torch op would wake torch's spinning threads
                window.append(saved)
        return window

    def _restore_window(self, window: list[torch.Tensor], state) -> None:
        sim = self.sim
        sim.q.from_numpy(window[0].numpy())
        sim.qd.from_numpy(window[1].numpy())
        if sim.refresh_every > 1:
            held = np.minimum(np.arange(sim.T) // sim.refresh_every, len(window[2]) - 1)
            sim.fluid_f.from_numpy(window[2].numpy()[held])
            sim.fluid_t.from_numpy(window[3].numpy()[held])
        if self.water_fields:
            for f, x in zip(self.water_fields, state[2:]):
                self._set_slot(f, 0, x)
            for f, saved in zip(self.water_fields[:3], window[-3:]):
                for k, x in zip(self._water_refresh_slots(), saved):
                    self._set_slot(f, k, x)

    def backward(self, state, control, params, grads, window=None):
        """Vector-Jacobian product of one control step. ``grads`` match ``read_output``'s tensors (None = 0);
        ``window``: ``capture_window()`` of this step's forward (empty or None: refill the slots).
        Returns gradients of (state..., tau, target, mass_scale, max_torque, drag)."""
        sim, T = self.sim, self.steps
        if window:
            self._load_control(control, params)
            self._restore_window(window, state)  # slot 0 of the window is ``state``
        else:
            self.load(state, control, params)
            sim.steps(0, T)                      # refill every slot of the window (fast kernels)
        self._zero_all_grads()
        nstate = 2 + len(self.water_fields)
        g_state, g_pw, g_Rw = grads[:nstate], grads[nstate], grads[nstate + 1]
        fields = [sim.q, sim.qd] + self.water_fields
        slots = [T, T] + [T * self.water_substeps] * len(self.water_fields)
        for f, k, g in zip(fields, slots, g_state):
            if g is not None:
                self._set_slot(f.grad, k, g)
        sim.k_kinematics(T)
        sim._zero_intermediate_grads()
        if g_pw is not None:
            sim.pw.grad.from_numpy(g_pw.detach().cpu().numpy())
        if g_Rw is not None:
            sim.Rw.grad.from_numpy(g_Rw.detach().cpu().numpy())
        sim.k_kinematics.grad(T)
        for t in range(T - 1, -1, -1):
            sim.backward_step(t)
        out = [self._get_slot(f.grad, 0) for f in fields]
        out += [torch.from_numpy(sim.tau.grad.to_numpy()), torch.from_numpy(sim.target.grad.to_numpy())]
        out += [torch.tensor(sim.model.mass_scale.grad[None]), torch.from_numpy(sim.model.max_torque.grad.to_numpy()[1:])]
        out += [torch.tensor(sim.fluid.drag.grad[None] if sim.fluid is not None else 0.0)]
        return out

    def default_drag(self) -> torch.Tensor:
        """The water's configured drag coefficient as a () tensor (0 without water)."""
        fluid = self.sim.fluid
        return torch.tensor(0.0 if fluid is None else fluid.config.drag_parameter, dtype=self.dtype)

    def _zero_all_grads(self):
        """Zero the gradients the reverse pass accumulates into: state, control, parameters, and with a water
        grid its state slots and (one launch) the sources of every step."""
        sim = self.sim
        for f in [sim.q, sim.qd, sim.tau, sim.target, sim.fluid_f, sim.fluid_t, sim.model.mass_scale,
                  sim.model.max_torque] + self.water_fields:
            f.grad.fill(0)
        if sim.fluid is not None:
            sim.fluid.drag.grad[None] = 0.0
            sim.fluid.zero_intermediate_grads()


class ControlStep(torch.autograd.Function):
    """torch op: (stepper, q, qd, *water, tau, target, mass_scale, max_torque, drag) -> (q', qd', *water', pw, Rw)."""

    @staticmethod
    def forward(ctx, stepper: DiffStepper, *inputs):
        nstate = 2 + len(stepper.water_fields)
        state, (tau, target, mass_scale, max_torque, drag) = inputs[:nstate], inputs[nstate:]
        ctx.stepper = stepper
        ctx.nstate = nstate
        outputs = stepper.forward(state, (tau, target), (mass_scale, max_torque, drag))
        window = stepper.capture_window() if any(ctx.needs_input_grad) else []
        ctx.save_for_backward(*inputs, *window)
        ctx.ninputs = len(inputs)
        return tuple(o.to(stepper.dtype) for o in outputs)

    @staticmethod
    def backward(ctx, *grads):
        saved = ctx.saved_tensors
        stepper, nstate = ctx.stepper, ctx.nstate
        inputs, window = saved[:ctx.ninputs], list(saved[ctx.ninputs:])
        state, (tau, target, mass_scale, max_torque, drag) = inputs[:nstate], inputs[nstate:]
        g = stepper.backward(state, (tau, target), (mass_scale, max_torque, drag), grads, window)
        return (None, *[x.to(i.dtype).reshape(i.shape) for x, i in zip(g, inputs)])


def control_step(stepper: DiffStepper, state, tau, target, mass_scale, max_torque, drag=None):
    """Differentiable control step: returns (new_state tuple, pw (N, nb, 3), Rw (N, nb, 3, 3)).

    ``drag``: () tensor, the water's drag coefficient (default: the configured one, no gradient)."""
    if drag is None:
        drag = stepper.default_drag()
    out = ControlStep.apply(stepper, *state, tau, target, mass_scale, max_torque, drag)
    nstate = len(state)
    return tuple(out[:nstate]), out[nstate], out[nstate + 1]
