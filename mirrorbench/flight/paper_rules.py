"""Three rules of the paper controller (:class:`~.controllers.PaperController`) as the authors' code
runs them, beside the readings ``paper`` / ``paper_text`` keep: the lateral rc cap, the settle
counter and the estimate the final move is computed from. The preset ``paper_authors``
(:data:`~.controllers.PAPER_VARIANTS`) switches all three to the authors' rule.

Source: the authors' public code, FSlxf/micro-UAV-landing-strategy at cd31bda (facts read from it,
no code copied; see also ``docs/facts.md``):

- ``pid.py``, ``position_pid_y(encoder, target, i)``: the main loop calls it with ``encoder = 0``
  and ``target = 0 - tvec3[1]``, so the error is ``e = encoder - target = tvec3[1]``: the marker's
  lateral offset in millimetres, right positive. What ``u`` is: ``pwm_out_yy = Kp e + Kd (e -
  e_prev)`` with Kp = Kd = 0.1 (the line with the Ki term is commented out), ``e_prev`` starting at
  0. The lateral output is ``15`` when ``u >= 350`` and ``int(0.5 u)`` otherwise: the cap of 15
  applies only at or above u = 350; below it, and for every negative u, the output is
  ``int(0.5 u)`` without a bound (u = 300 gives 150). Then ``<= -4``: 5 more to the left and the
  forward output zeroed; ``>= 4``: 5 more to the right and the forward output zeroed; strictly
  between -4 and 4: 0.
- djitellopy's ``Tello.send_rc_control`` (which the authors call) clamps every channel to
  [-100, 100] before sending ``rc``: the unbounded ``int(0.5 u)`` reaches the drone as at most 100.
- ``main—caculate_RT_Aruco.py``: ``j = 0`` once, before the loop; in autonomous mode (key ``o``),
  every loop iteration runs ``if j < 230 and vals[1] == 0 and -4 < vals[0] < 4: j = j + 1``
  (``vals[1]`` the forward output, ``vals[0]`` the lateral one; both are globals that keep their
  last value on an iteration without a detection), and the descent stage begins at ``j >= 230``.
  Nothing ever sets ``j`` back to 0: the counter is CUMULATIVE, every iteration with both outputs
  zero since the program started counts, whatever came between. (Issue 22 reads it the other way
  round, "their settle counter counts consecutive frames, ours cumulative ones"; the code above says
  cumulative, and the earlier reading ``paper`` keeps, ``consecutive_s``, is the consecutive one:
  any non-zero command restarts it. ``consecutive_frames`` is here for the issue's reading.)
- ``precision_landing(tvec3)``: ``move_forward(abs(int(tvec3[0] / 10)))`` with the ``tvec3`` of
  the iteration that met ``abs(tvec3[2]) < 700 and y_pwm_out == 0`` (then ``sleep(0.5)``, the move,
  ``sleep(0.5)``, ``land``): the last estimate before the pause, millimetres truncated to cm by
  ``int``, no averaging.

Not in the sources: the rate of the authors' loop in flight. It iterates as fast as its detection
runs (djitellopy's frame reader hands back the latest frame, the same one again if no new one came);
Table 1's 40-86 FPS were measured on a tripod, not in flight. Here one loop iteration is one control
tick, so the 230 iterations last 230 / control rate: 23 s at the Monte Carlo's 10 Hz, 7.67 s at
30 Hz. The strategy resets the controller (and so the count) when autonomy starts, as the
authors' counting starts with their autonomous mode, and after a search, which they do not have.
Also not modelled: the authors' ``sleep(0.5)`` sends nothing (the drone keeps the last rc,
descent included), and a move below the SDK's 20 cm is refused by the Tello, which stops their
script with an exception; here the pause hovers (rc 0) and the move is raised to 20 cm unless
``exact_final``.
"""

from __future__ import annotations

#: ``y_cap_rule``: ``clamp`` (``paper``, ``paper_text``: ``int(0.5 u)`` clamped to +/-15 for
#: either sign) or ``authors`` (15 only when u >= 350, else ``int(0.5 u)``).
Y_CAP_RULES = ("clamp", "authors")
#: ``settle_counter`` (see :class:`SettleCounter`).
SETTLE_COUNTERS = ("consecutive_s", "cumulative_frames", "consecutive_frames")
#: ``final_estimate``: ``pause_mean`` (the mean of the pause's estimates, rounded: the text's
#: "average X and Y during hovering") or ``trigger`` (the authors' last estimate, truncated).
FINAL_ESTIMATES = ("pause_mean", "trigger")
#: djitellopy's ``send_rc_control`` clamps every channel to this.
RC_LIMIT = 100


def _sgn(x: float) -> int:
    return 1 if x > 0 else -1 if x < 0 else 0


def lateral_rc(u: float, rule: str = "clamp", gain: float = 0.5, cap: int = 15, sat_u: float = 350.0,
               deadband: int = 4, offset: int = 5) -> int:
    """The lateral rc (right positive) for the PID output ``u`` of the lateral error in mm.

    ``clamp``: ``v = int(gain u)`` clamped to +/-``cap``. ``authors``: ``v = cap if u >= sat_u else
    int(gain u)`` (no bound below ``sat_u``). Then ``0`` if ``-deadband < v < deadband``, else
    ``v + offset sgn(v)``; the result is clamped to +/-100 as djitellopy sends it.
    """
    if rule == "authors":
        v = cap if u >= sat_u else int(gain * u)
    elif rule == "clamp":
        v = max(-cap, min(cap, int(gain * u)))
    else:
        raise ValueError(f"y_cap_rule {rule!r}: one of {', '.join(Y_CAP_RULES)}")
    if -deadband < v < deadband:
        return 0
    return max(-RC_LIMIT, min(RC_LIMIT, v + offset * _sgn(v)))


class SettleCounter:
    """When the approach has hovered long enough to descend. ``tick`` once per approach tick with
    the rc the approach outputs (``lr``, ``fb``) and whether a new estimate came (``fresh``):

    - ``consecutive_s`` (``paper``, ``paper_text``): the time since both outputs became 0 on a tick
      with a new estimate; a tick with a new estimate and a non-zero output restarts it; done after
      ``seconds``. Ticks without an estimate change nothing.
    - ``cumulative_frames`` (``paper_authors``, the authors' ``j``): +1 on every tick, with or
      without a new estimate, whose outputs satisfy ``fb == 0 and -deadband < lr < deadband``; never
      reset (until :meth:`reset`); done at ``frames``.
    - ``consecutive_frames``: as ``cumulative_frames``, but a tick that does not satisfy the
      condition sets the count back to 0.
    """

    def __init__(self, mode: str = "consecutive_s", frames: int = 230, seconds: float = 230 / 30.0,
                 deadband: int = 4):
        if mode not in SETTLE_COUNTERS:
            raise ValueError(f"settle_counter {mode!r}: one of {', '.join(SETTLE_COUNTERS)}")
        self.mode, self.frames, self.seconds, self.deadband = mode, int(frames), float(seconds), int(deadband)
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self.zero_since: float | None = None

    def tick(self, t_s: float, lr: int, fb: int, fresh: bool) -> None:
        if self.mode == "consecutive_s":
            if fresh:
                if lr == 0 and fb == 0:
                    if self.zero_since is None:
                        self.zero_since = t_s
                else:
                    self.zero_since = None
            return
        if fb == 0 and -self.deadband < lr < self.deadband:
            if self.count < self.frames:  # the authors' `j < 230` guard
                self.count += 1
        elif self.mode == "consecutive_frames":
            self.count = 0

    def done(self, t_s: float) -> bool:
        if self.mode == "consecutive_s":
            return self.zero_since is not None and t_s - self.zero_since >= self.seconds
        return self.count >= self.frames


def final_move_cm(p_body_m, rule: str) -> tuple[int, int]:
    """(forward, right) of the final move in whole cm from a body-frame estimate (m): ``trigger`` as
    the authors, ``abs(int(x_mm / 10))`` and ``int(y_mm / 10)`` (truncated); ``pause_mean``
    rounded."""
    x, y = float(p_body_m[0]), float(p_body_m[1])
    if rule == "trigger":
        return abs(int(1000.0 * x / 10)), int(1000.0 * y / 10)
    return int(round(abs(x) * 100.0)), int(round(y * 100.0))
