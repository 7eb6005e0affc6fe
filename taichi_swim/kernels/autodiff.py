"""Reverse-mode gradients of control steps through body, contacts and water, bridged to torch.

A control step maps (``State``, ``Control``, parameters) to the next ``State`` through ``steps`` simulation
steps: ``control_step(stepper, state, control, mass_scale, max_torque)``, differentiable with respect to the
state's q, qd and water, the control's tau and target, and the parameters. ``ControlStep`` is the
``torch.autograd.Function`` around it: forward runs the fast kernels and keeps its inputs
(the state at the control-step boundary: checkpointing, memory O(H · state)), the body states of the window's
simulation steps and, with a water grid, its surface and velocities at the water-refresh steps, the only water
slots the reverse pass reads (``DiffStepper.capture_window``: ~6 kB per env, ~19 kB more with the 32² grid; all
the grid's slots would cost ~300 kB). Backward restores them and, step by step in reverse, recomputes the step's
body intermediates and runs the adjoints of the differentiable kernels (one kernel per stage, one loop per tree
level; up to ``dynamics.SERIAL_LEVEL_MAX_ENVS`` envs on the CPU these loops run on the calling thread).
Chaining ``control_step`` over H steps is a differentiable rollout; torch's autograd takes care of the time axis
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
from .state import WATER_FIELDS, Control, State, check_finite, load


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


@ti.func
def _slot_index(field: ti.template(), k, I):
    return ti.Vector([k] + [I[d] for d in ti.static(range(len(field.shape) - 1))])


class DiffStepper:
    """Differentiable control steps of one ``Simulator`` built with ``requires_grad=True``.

    ``state_names``: the State fields a step reads and writes (q, qd and, with a water grid, ``WATER_FIELDS``).
    Parameters: mass_scale (), max_torque (nj,) [N·m] and drag () (the water's drag coefficient,
    ``WaterGrid.drag``; ignored without water).
    """

    def __init__(self, sim: Simulator):
        if not sim.requires_grad:
            raise ValueError("DiffStepper needs a Simulator built with requires_grad=True")
        self.sim = sim
        self.steps = sim.T - 1
        self.state_names = ("q", "qd") + (WATER_FIELDS if sim.has_grid else ())
        self.water_fields = [sim.water.eta, sim.water.u, sim.water.v, sim.water.disp_in] if sim.has_grid else []
        self.water_substeps = sim.water.S if sim.has_grid else 1
        self.dtype = torch.float64 if sim.q.dtype == ti.f64 else torch.float32

    # ------------------------------------------------------------------ host <-> fields (one slot per launch)
    def _set_slot(self, field, k, value: torch.Tensor):
        _write_slot(field, k, value.detach().cpu().to(self.dtype).contiguous())

    def _get_slot(self, field, k) -> torch.Tensor:
        out = torch.empty(field.shape[1:], dtype=self.dtype)
        _read_slot(field, k, out)
        return out

    def _state_fields(self) -> list:
        """The simulator fields of ``state_names``, in that order."""
        return [self.sim.q, self.sim.qd] + self.water_fields

    def load(self, state: State, control: Control, params) -> None:
        """Write the state into slot 0, the control and the parameters into the fields."""
        load(self.sim, state, control)
        self._load_params(params)

    def _load_params(self, params) -> None:
        sim = self.sim
        mass_scale, max_torque, drag = params
        sim.model.mass_scale[None] = float(mass_scale)
        if sim.water is not None:
            sim.water.drag[None] = float(drag)
        mt = sim.model.max_torque.to_numpy()
        mt[1:] = max_torque.detach().cpu().numpy()
        sim.model.max_torque.from_numpy(mt)

    def read_output(self) -> list[torch.Tensor]:
        """The last slot: the tensors of ``state_names``, then body positions (N, nb, 3), rotations (N, nb, 3, 3),
        and each body's spatial velocity (N, nb, 3) each: the velocity of its point at the root's origin and its
        angular velocity, world frame (``Simulator``'s frame)."""
        sim, T = self.sim, self.steps
        out = [self._get_slot(sim.q, T), self._get_slot(sim.qd, T)]
        out += [self._get_slot(f, T * self.water_substeps) for f in self.water_fields]
        sim.kinematics(T)       # the fast kernel: the same poses, one kernel less to compile
        return out + [torch.from_numpy(f.to_numpy()) for f in (sim.pw, sim.Rw, sim.v, sim.w)]

    def forward(self, state: State, control: Control, params) -> list[torch.Tensor]:
        """Run one control step (fast kernels); returns ``read_output()``."""
        self.load(state, control, params)
        self.sim.steps(0, self.steps)
        return self.read_output()

    def _water_refresh_slots(self) -> list[int]:
        """Internal water slots of the water-refresh steps after step 0, whose surface and velocities the
        reverse pass reads (the water adjoints themselves are linear and read no values)."""
        water = self.sim.water
        return [t * water.S for t in range(water.refresh_every, self.steps, water.refresh_every)]

    def capture_window(self) -> list[torch.Tensor]:
        """After ``forward``: what ``backward`` needs of the window's slots so it need not rerun them, as tensors
        [q (T+1, N, nq), qd (T+1, N, nv), water force and torque (R, N, nb, 3) at the R water-refresh steps
        whose value later steps hold] and, with a water grid, eta, u, v at the refresh steps after step 0
        (e.g. (1, N, R, R), (1, N, R+1, R), (1, N, R, R+1): the other water slots are never read backward)."""
        sim = self.sim
        window = [torch.from_numpy(sim.q.to_numpy()), torch.from_numpy(sim.qd.to_numpy())]
        if sim.refresh_every > 1:
            window += [torch.from_numpy(f.to_numpy()[0:self.steps:sim.refresh_every])
                       for f in (sim.water_f, sim.water_t)]
        if self.water_fields:
            slots = self._water_refresh_slots()
            for f in self.water_fields[:3]:
                saved = torch.empty((len(slots),) + f.shape[1:], dtype=self.dtype)
                for i, k in enumerate(slots):
                    _read_slot(f, k, saved[i])     # in place: a large torch op would wake torch's spinning threads
                window.append(saved)
        return window

    def _restore_window(self, window: list[torch.Tensor], state: State) -> None:
        sim = self.sim
        sim.q.from_numpy(window[0].numpy())
        sim.qd.from_numpy(window[1].numpy())
        if sim.refresh_every > 1:
            held = np.minimum(np.arange(sim.T) // sim.refresh_every, len(window[2]) - 1)
            sim.water_f.from_numpy(window[2].numpy()[held])
            sim.water_t.from_numpy(window[3].numpy()[held])
        if self.water_fields:
            for f, name in zip(self.water_fields, WATER_FIELDS):
                self._set_slot(f, 0, getattr(state, name))
            for f, saved in zip(self.water_fields[:3], window[-3:]):
                for k, x in zip(self._water_refresh_slots(), saved):
                    self._set_slot(f, k, x)

    def backward(self, state: State, control: Control, params, grads, window=None) -> list[torch.Tensor]:
        """Vector-Jacobian product of one control step. ``grads`` match ``read_output``'s tensors (None = 0);
        ``window``: ``capture_window()`` of this step's forward (empty or None: refill the slots).
        Returns gradients of (the tensors of ``state_names``..., tau, target, mass_scale, max_torque, drag)."""
        sim, T = self.sim, self.steps
        if window:
            load(sim, state, control)            # the control; slot 0 of the window is ``state``
            self._load_params(params)
            self._restore_window(window, state)
        else:
            self.load(state, control, params)
            sim.steps(0, T)                      # refill every slot of the window (fast kernels)
        self._zero_all_grads()
        nstate = len(self.state_names)
        fields = self._state_fields()
        slots = [T, T] + [T * self.water_substeps] * len(self.water_fields)
        for f, k, g in zip(fields, slots, grads[:nstate]):
            if g is not None:
                self._set_slot(f.grad, k, g)
        sim.kinematics(T)
        sim._zero_intermediate_grads()
        for f, g in zip((sim.pw, sim.Rw, sim.v, sim.w), grads[nstate:]):
            if g is not None:
                f.grad.from_numpy(g.detach().cpu().numpy())
        sim.adjoint(sim.k_kinematics, T)
        for t in range(T - 1, -1, -1):
            sim.backward_step(t)
        out = [self._get_slot(f.grad, 0) for f in fields]
        out += [torch.from_numpy(sim.tau.grad.to_numpy()), torch.from_numpy(sim.target.grad.to_numpy())]
        out += [torch.tensor(sim.model.mass_scale.grad[None]),
                torch.from_numpy(sim.model.max_torque.grad.to_numpy()[1:])]
        out += [torch.tensor(sim.water.drag.grad[None] if sim.water is not None else 0.0)]
        return out

    def default_drag(self) -> torch.Tensor:
        """The water's configured drag coefficient as a () tensor (0 without water)."""
        water = self.sim.water
        return torch.tensor(0.0 if water is None else water.config.drag_parameter, dtype=self.dtype)

    def _zero_all_grads(self):
        """Zero the gradients the reverse pass accumulates into: state, control, parameters, and with a water
        grid its state slots and (one launch) the sources of every step."""
        sim = self.sim
        for f in [sim.q, sim.qd, sim.tau, sim.target, sim.water_f, sim.water_t, sim.model.mass_scale,
                  sim.model.max_torque]:
            f.grad.fill(0)
        if sim.water is not None:
            sim.water.drag.grad[None] = 0.0
            sim.water.zero_state_grads()
            sim.water.zero_intermediate_grads()


class ControlStep(torch.autograd.Function):
    """torch op: (stepper, control's body_force and body_torque, *state tensors (``stepper.state_names``), tau,
    target, mass_scale, max_torque, drag) -> ``read_output()``'s tensors. ``control_step`` is the State form."""

    @staticmethod
    def forward(ctx, stepper: DiffStepper, wrench, *inputs):
        nstate = len(stepper.state_names)
        ctx.stepper, ctx.wrench, ctx.nstate, ctx.ninputs = stepper, wrench, nstate, len(inputs)
        state, control, params = ControlStep._unpack(stepper, wrench, inputs)
        outputs = stepper.forward(state, control, params)
        window = stepper.capture_window() if any(ctx.needs_input_grad) else []
        ctx.save_for_backward(*inputs, *window)
        return tuple(o.to(stepper.dtype) for o in outputs)

    @staticmethod
    def backward(ctx, *grads):
        saved = ctx.saved_tensors
        inputs, window = saved[:ctx.ninputs], list(saved[ctx.ninputs:])
        state, control, params = ControlStep._unpack(ctx.stepper, ctx.wrench, inputs)
        g = ctx.stepper.backward(state, control, params, grads, window)
        return (None, None, *[x.to(i.dtype).reshape(i.shape) for x, i in zip(g, inputs)])

    @staticmethod
    def _unpack(stepper: DiffStepper, wrench, inputs):
        """(State of the step's inputs (body arrays unused), Control, (mass_scale, max_torque, drag))."""
        nstate = len(stepper.state_names)
        named = dict(zip(stepper.state_names, inputs[:nstate]))
        tau, target, mass_scale, max_torque, drag = inputs[nstate:]
        empty = torch.empty(0)
        state = State(body_pos=empty, body_rot=empty, body_lin_vel=empty, body_ang_vel=empty, **named)
        return state, Control(tau, target, *wrench), (mass_scale, max_torque, drag)


def control_step(stepper: DiffStepper, state: State, control: Control, mass_scale: torch.Tensor,
                 max_torque: torch.Tensor, drag: torch.Tensor | None = None) -> State:
    """Differentiable control step (``stepper.steps`` simulation steps): the next ``State``, whose tensors carry
    autograd graphs back to ``state``'s q, qd and water, ``control``'s tau and target, and the parameters.

    ``control.body_force`` / ``body_torque`` are applied without gradient. ``mass_scale`` () and
    ``max_torque`` (nj,) [N·m] tensors; ``drag`` () the water's drag coefficient (default: the configured one,
    no gradient). The input state's body arrays are not read."""
    state.check(stepper.sim)
    control.check(stepper.sim)
    check_finite(control)
    if drag is None:
        drag = stepper.default_drag()
    inputs = [getattr(state, name) for name in stepper.state_names]
    wrench = (control.body_force.detach(), control.body_torque.detach())
    out = ControlStep.apply(stepper, wrench, *inputs, control.tau, control.target, mass_scale, max_torque, drag)
    nstate = len(stepper.state_names)
    pos, rot, v, w = out[nstate:]
    v_origin = v + torch.cross(w, pos - pos[:, :1], dim=-1)    # v is the velocity at the root origin
    return State(body_pos=pos, body_rot=rot, body_lin_vel=v_origin, body_ang_vel=w,
                 **dict(zip(stepper.state_names, out)))
