"""The pusher of section III-B on a real (or fake) LEGO Mindstorms EV3 brick, as a ``World``.

Maye & Engel (ICRA 2011), III-B: 4 locomotion actions (little/hard left/right) and 4 arm actions
(left/right arm up/down); the ultrasonic distance profile recorded during each movement is
classified into footnote 1's 5 values; lowering an arm onto the object is punished, detected
"by comparing the control commands for the arm motors with their actual position"; the
III-B-3 rewards come from a sub-function that plays the observer, or from a person.

Each action starts its motors with one step-move frame and then, ``sample_hz`` times a second,
reads the ultrasonic, every tacho and every busy flag in one frame (the profile), until the
motors are done (at least ``min_samples`` samples). The profile (cm, ``inf`` = no echo) goes to
:func:`sensorimotor.adapters.profile.classify_profile` and stays in ``info["raw"]``, so a log
can be reclassified with other thresholds.

Blocked arm: an arm being lowered whose tacho stops changing for ``stall_ticks`` samples while
its motor is busy, or that ends farther than ``tolerance_deg`` from the commanded angle, is
blocked: its motor is stopped, it is driven back up, the step's feedback is the penalty (-1)
and the arm counts as up. Arm angles are measured from where they were at ``reset`` (up).

Feedback: with ``[observer] rewards = "rules"`` the III-B-3 rules of
:class:`sensorimotor.adapters.pusher_task.PusherObserver` are applied on the PC from the arm
state, the action and the object the experimenter said is in front (``reset(options={"object":
...})`` or :meth:`EV3PusherWorld.place`); with ``"person"`` only the penalty comes from the
world and a person's rewards come over the bus.

Safety: every move is a bounded step move that brakes at its end; a move still busy after its
timeout is stopped; :meth:`EV3PusherWorld.request_stop` (the CLI's Ctrl-C) stops all motors at
the next sample; a lost connection is retried ``reconnect_tries`` times, and after a reconnect
all motors are stopped first; if it cannot be restored, :class:`BrickConnectionError` says so;
``close()`` stops all motors (safe twice).

Not deterministic: a robot is not (``check_world``'s same-seed check does not apply), but
observations, feedback and info follow the ``World`` contract.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sensorimotor.adapters.ev3.config import RobotConfig
from sensorimotor.adapters.ev3.transport import (
    BrickConnectionError,
    BrickError,
    BrickTransport,
    Channel,
    Sample,
    open_channel,
)
from sensorimotor.adapters.profile import PROFILE_LABELS, ProfileClass, classify_profile
from sensorimotor.adapters.pusher_task import (
    ARM_STATES,
    PUSHER_ACTIONS,
    PusherObserver,
    action_mask,
    arm_action,
    arm_state,
    locomotion,
)
from sensorimotor.adapters.world import Info, check_action

__all__ = ["EV3PusherWorld", "Motion"]


@dataclass
class Motion:
    """What one movement did: its profile and how the motors ended."""

    profile: list[float] = field(default_factory=list)
    start: Sample | None = None
    end: Sample | None = None
    stalled: bool = False
    timed_out: bool = False
    interrupted: bool = False
    late: int = 0
    """Samples taken later than their tick (the link or the PC is too slow for sample_hz)."""


class Recording(Protocol):
    """What the world needs of a trace recorder
    (:class:`sensorimotor.adapters.ev3.trace.TraceRecorder`): a channel that records every
    frame, and a mark per reset and step.  Named here so that the trace module imports the
    world (to replay a trace) and the world imports no trace."""

    def wrap(self, channel: Channel) -> Channel: ...

    def mark(self, mark: str, **data: Any) -> None: ...


class EV3PusherWorld:
    """The III-B pusher on an EV3 brick (see the module docstring).

    ``transport``: a :class:`BrickTransport` (default: one for ``config``, connected at the
    first ``reset``). ``observer``: the III-B-3 rules (default :class:`PusherObserver`).
    ``clock``/``sleep``: for pacing the samples (``time.monotonic``/``time.sleep``).
    ``trace``: a :class:`Recording` (a :class:`sensorimotor.adapters.ev3.trace.TraceRecorder`)
    that records every frame and
    reply (on the default transport) and marks each reset and step.
    """

    name = "ev3-pusher"
    n_actions = 8
    n_sensors = 5
    action_labels = PUSHER_ACTIONS
    sensor_labels = PROFILE_LABELS

    def __init__(
        self,
        config: RobotConfig,
        *,
        transport: BrickTransport | None = None,
        observer: PusherObserver | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        trace: Recording | None = None,
    ) -> None:
        self.config = config
        self.trace = trace
        if trace is not None:
            if transport is not None:
                raise ValueError("give a trace or a transport, not both (the trace records it)")
            transport = BrickTransport(
                config, channel_factory=lambda c: trace.wrap(open_channel(c))
            )
        self.transport = transport if transport is not None else BrickTransport(config)
        self.observer = observer if observer is not None else PusherObserver()
        self._clock = clock
        self._sleep = sleep
        ports = config.ports
        self._arm_port = {"left": ports.left_arm, "right": ports.right_arm}
        self._arm_polarity = {
            "left": config.arms.left_polarity,
            "right": config.arms.right_polarity,
        }
        self._up: dict[str, float] = {"left": 0.0, "right": 0.0}
        self._down = {"left": False, "right": False}
        self._label: str | None = config.observer.object
        self._announce: str | None = None
        self._pending: tuple[str | None] | None = None
        self._stepping = False
        self._place_lock = threading.Lock()
        self._stop_requested = False
        self._rng: np.random.Generator | None = None
        self._open = False
        self._last: Sample | None = None
        self._motion: Motion | None = None
        self.reconnects = 0
        """Connections restored after a loss, since the world was made."""
        self.steps = 0

    # -- the experimenter ---------------------------------------------------------------
    def place(self, label: str | None) -> None:
        """The experimenter says object ``label`` is now in front of the robot (thread-safe);
        it is used by the reward rules from the next step on (from the step after the one
        under way, if one is) and reported as that step's ``info["placed"]``."""
        with self._place_lock:
            if self._stepping:
                self._pending = (label,)
            else:
                self._label, self._announce = label, label

    @property
    def object_label(self) -> str | None:
        """The object the rules take to be in front."""
        return self._label

    def request_stop(self) -> None:
        """Stop the motors at the next sample and end the step early (for Ctrl-C; only sets a
        flag, so it is safe to call from a signal handler); until the next ``reset``."""
        self._stop_requested = True

    # -- contract -----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, Info]:
        """Connect (if needed), stop all motors, take the arms' present angles as up, read a
        standing profile as s(0)."""
        options = dict(options or {})
        unknown = set(options) - {"object"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        self._rng = np.random.default_rng(seed)
        self._stop_requested = False
        if not self.transport.connected:
            self.transport.connect()
        self.transport.stop()
        self._open = True
        first = self.transport.sample()
        for side, port in self._arm_port.items():
            self._up[side] = first.tachos[port]
        self._down = {"left": False, "right": False}
        placed = None
        with self._place_lock:
            if "object" in options:
                self._label = options["object"]
            self._announce = self._pending = None
            placed = self._label
        motion = self._still(self.config.sensor.still_samples)
        obs = self._classify(motion.profile)
        info = self._info(self._label, motion, placed=placed)
        if self.trace is not None:
            self.trace.mark("reset", seed=seed, obs=obs, object=self._label)
        return obs, info

    def step(self, action: int) -> tuple[int, int, Info]:
        """Execute ``action`` on the robot, sampling the profile meanwhile."""
        self._require_open()
        action = check_action(action, self.n_actions)
        with self._place_lock:
            self._stepping = True
            label, placed, self._announce = self._label, self._announce, None
        executed = self.action_mask()[action]
        t0 = self._clock()
        try:
            motion, blocked, reconnected = self._act(action, executed)
        finally:
            with self._place_lock:
                self._stepping = False
                if self._pending is not None:
                    (self._label,), self._pending = self._pending, None
                    placed = self._label
        obs = self._classify(motion.profile)
        feedback = self._feedback(
            label, action, blocked, executed and not motion.interrupted and not reconnected, obs
        )
        self.steps += 1
        info = self._info(label, motion, placed=placed)
        info.update(
            executed=executed,
            blocked=blocked,
            reconnected=reconnected,
            duration_s=self._clock() - t0,
        )
        if self.trace is not None:
            self.trace.mark(
                "step", action=action, obs=obs, feedback=feedback, blocked=blocked, object=label
            )
        return obs, feedback, info

    def _act(self, action: int, executed: bool) -> tuple[Motion, bool, int]:
        """Run one action; (its motion, blocked, 1 if the connection was restored)."""
        blocked = False
        reconnected = 0
        try:
            move, arm = locomotion(action), arm_action(action)
            if not executed:
                motion = self._still(self.config.sensor.still_samples)
            elif move is not None:
                motion = self._locomotion(*move)
            elif arm is not None and arm[1]:
                motion, blocked = self._lower(arm[0])
            elif arm is not None:
                motion = self._raise(arm[0])
            else:  # check_action let through an action the task does not know
                raise AssertionError(f"action {action} is neither a move nor an arm action")
        except BrickConnectionError as exc:
            motion = self._recover(action, exc)
            reconnected = 1
        return motion, blocked, reconnected

    def close(self) -> None:
        """Stop all motors and close the connection; safe to call twice."""
        self._open = False
        if self.transport.connected:
            with contextlib.suppress(BrickError):
                self.transport.stop()
        self.transport.close()

    def __enter__(self) -> EV3PusherWorld:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- state --------------------------------------------------------------------------
    def action_mask(self) -> tuple[bool, ...]:
        return action_mask(self._down["left"], self._down["right"])

    def arm_up_tacho(self, side: str) -> float:
        """The tacho of the ``left`` or ``right`` arm's motor that counts as up (its angle at
        ``reset``)."""
        return self._up[side]

    @property
    def arm_state(self) -> int:
        """0 both up, 1 left down, 2 right down, 3 both down."""
        return arm_state(self._down["left"], self._down["right"])

    def _require_open(self) -> None:
        if not self._open:
            raise RuntimeError("EV3PusherWorld used before reset (or after close)")

    def _classify(self, profile: list[float]) -> int:
        c = self.config.classifier
        return classify_profile(profile, c.variance_threshold, c.edge)

    def _feedback(
        self, label: str | None, action: int, blocked: bool, executed: bool, obs: int
    ) -> int:
        if blocked:
            return self.observer.blocked_penalty
        if self.config.observer.rewards != "rules":
            return 0
        return self.observer.feedback(
            label,
            action,
            blocked=False,
            executed=executed,
            left_down=self._down["left"],
            right_down=self._down["right"],
            in_sight=obs != int(ProfileClass.NOTHING_IN_SIGHT),
        )

    def _info(self, label: str | None, motion: Motion, *, placed: str | None) -> Info:
        end = motion.end
        return {
            "object": label,
            "action_mask": self.action_mask(),
            "raw": [float(x) for x in motion.profile],
            "arm_state": self.arm_state,
            "arm_state_label": ARM_STATES[self.arm_state],
            "placed": placed,
            "pushed": None,
            "executed": True,
            "blocked": False,
            "tachos": dict(end.tachos) if end is not None else {},
            "samples": len(motion.profile),
            "late_samples": motion.late,
            "timed_out": motion.timed_out,
            "interrupted": motion.interrupted,
            "reconnected": 0,
        }

    # -- movements ----------------------------------------------------------------------
    def _locomotion(self, sign: int, hard: bool) -> Motion:
        drive = self.config.drive
        cm = drive.hard_cm if hard else drive.little_cm
        degrees = drive.degrees(cm)
        moves = {
            port: sign * pol * degrees
            for port, pol in zip(self.config.ports.drive, drive.polarity, strict=True)
        }
        return self._run(
            moves,
            speed=drive.speed,
            power=drive.mode == "power",
            brake=drive.brake,
            timeout_s=drive.timeout_s,
        )

    def _arm_target(self, side: str, down: bool) -> float:
        angle = self.config.arms.down_deg if down else 0
        return self._up[side] + self._arm_polarity[side] * angle

    def _move_arm(self, side: str, target: float, watch: bool) -> Motion:
        arms = self.config.arms
        port = self._arm_port[side]
        current = self._last.tachos[port] if self._last is not None else self._up[side]
        degrees = round(target - current)
        return self._run(
            {port: degrees} if degrees else {},
            speed=arms.speed,
            power=arms.mode == "power",
            brake=arms.brake,
            timeout_s=arms.timeout_s,
            watch=port if watch else None,
        )

    def _lower(self, side: str) -> tuple[Motion, bool]:
        target = self._arm_target(side, down=True)
        motion = self._move_arm(side, target, watch=True)
        if motion.interrupted:
            return motion, False
        port = self._arm_port[side]
        assert motion.end is not None
        error = abs(target - motion.end.tachos[port])
        blocked = motion.stalled or error > self.config.arms.tolerance_deg
        if blocked:
            self.transport.stop((port,), brake=True)
            back = self._move_arm(side, self._arm_target(side, down=False), watch=False)
            motion.end = back.end or motion.end
            motion.late += back.late
        else:
            self._down[side] = True
        return motion, blocked

    def _raise(self, side: str) -> Motion:
        motion = self._move_arm(side, self._arm_target(side, down=False), watch=False)
        if not motion.interrupted:
            self._down[side] = False
        return motion

    def _still(self, samples: int) -> Motion:
        return self._run({}, speed=0, power=False, brake=True, timeout_s=math.inf, least=samples)

    def _run(
        self,
        moves: dict[str, int],
        *,
        speed: int,
        power: bool,
        brake: bool,
        timeout_s: float,
        watch: str | None = None,
        least: int | None = None,
    ) -> Motion:
        """Start ``moves`` and sample until they are done (see the module docstring)."""
        sensor, arms = self.config.sensor, self.config.arms
        minimum = least if least is not None else sensor.min_samples
        period = 1.0 / sensor.sample_hz
        motion = Motion()
        self._motion = motion
        if moves:
            self.transport.move(moves, speed=speed, power=power, brake=brake)
        ports = tuple(moves)
        t0 = self._clock()
        progress_at: float | None = None
        still = 0
        ticks = 0
        while True:
            sample = self.transport.sample()
            self._last = sample
            motion.start = motion.start or sample
            motion.end = sample
            motion.profile.append(sample.distance_cm)
            ticks += 1
            busy = any(sample.busy[p] for p in ports)
            if self._stop_requested:
                self.transport.stop()
                motion.interrupted = True
                break
            if watch is not None and busy:
                tacho = sample.tachos[watch]
                if progress_at is None or abs(tacho - progress_at) >= arms.stall_deg:
                    progress_at, still = tacho, 0
                else:
                    still += 1
                    if still >= arms.stall_ticks:
                        motion.stalled = True
                        self.transport.stop((watch,), brake=True)
                        busy = False
            if not busy and ticks >= minimum:
                break
            if self._clock() - t0 > timeout_s:
                if busy:
                    self.transport.stop(ports, brake=True)
                motion.timed_out = motion.timed_out or busy
                if ticks >= minimum or not busy:
                    break
            wait = t0 + ticks * period - self._clock()
            if wait > 0:
                self._sleep(wait)
            else:
                motion.late += 1
        return motion

    # -- connection loss ----------------------------------------------------------------
    def _recover(self, action: int, error: BrickConnectionError) -> Motion:
        """Reconnect, stop every motor, re-read the arms; or raise a clear error."""
        partial = self._motion or Motion()
        tries = self.config.brick.reconnect_tries
        last: BaseException = error
        for _ in range(tries):
            if self.config.brick.reconnect_delay_s:
                self._sleep(self.config.brick.reconnect_delay_s)
            try:
                self.transport.reconnect()
                self.transport.stop()
                sample = self.transport.sample()
            except BrickError as exc:
                last = exc
                continue
            self.reconnects += 1
            self._last = sample
            half = self.config.arms.down_deg / 2
            for side, port in self._arm_port.items():
                angle = self._arm_polarity[side] * (sample.tachos[port] - self._up[side])
                self._down[side] = angle > half
            partial.end = sample
            partial.profile.append(sample.distance_cm)
            partial.interrupted = True
            return partial
        self._open = False
        raise BrickConnectionError(
            f"lost the connection to the {self.transport.description} during "
            f"{PUSHER_ACTIONS[action]!r} ({error}); {tries} reconnect tries failed "
            f"(last: {last}). The motors could not be told to stop: every move is a bounded "
            "step move that brakes at its end, but look at the robot before going on."
        ) from None
