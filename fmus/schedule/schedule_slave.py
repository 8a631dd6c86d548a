"""MorphingSchedule: the straight-line morphing manoeuvre of
:class:`morphsim.control.schedule.MorphingSchedule` as an FMI 2.0 co-simulation slave.

Its outputs are the shape and its first two time derivatives at the current communication
point; they depend on time only. The default is the paper's manoeuvre, (0, 0.8) -> (1, 0) over
10 s from t = 10 s, with the C^2 quintic profile.
"""

from __future__ import annotations

import operator

from pythonfmu import DefaultExperiment

from morphsim.aircraft.parameters import SPAN_RATIO_RANGE, SWEEP_RATIO_RANGE
from morphsim.control.schedule import PROFILES, MorphingSchedule
from morphsim.fmu_common import ClockedSlave

__all__ = ["MorphingScheduleSlave"]


#: The outputs: name, unit, description, and the MorphingState field each reads.
_OUTPUTS = (
    ("sweep_ratio", "1", "Sweep ratio lambda", "sweep_ratio"),
    ("sweep_rate_per_s", "1/s", "dlambda/dt", "sweep_rate"),
    ("sweep_accel_per_s2", "1/s2", "d2lambda/dt2", "sweep_accel"),
    ("span_ratio", "1", "Span ratio xi", "span_ratio"),
    ("span_rate_per_s", "1/s", "dxi/dt", "span_rate"),
    ("span_accel_per_s2", "1/s2", "d2xi/dt2", "span_accel"),
)
_FIELDS = {name: attr for name, _, _, attr in _OUTPUTS}


class MorphingScheduleSlave(ClockedSlave):
    """A smooth transition between two wing shapes."""

    #: The default morph (10 s from t = 10 s) and 10 s at its end shape; 10 ms resolves the
    #: quintic's derivatives (the outputs are exact at every communication point).
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=30.0, step_size=0.01)

    description = "Straight-line morphing between two shapes (lambda, xi); quintic (C2) default"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._schedule: MorphingSchedule | None = None
        # (time, schedule, its state there): the six outputs are read together at each
        # communication point, so the schedule is evaluated once per point, not once per output.
        self._at: tuple | None = None

        def invalidate():
            self._schedule = None

        par = self.real
        par(
            "start_time_s",
            "parameter",
            10.0,
            "s",
            "Time the morphing begins",
            -1e9,
            1e9,
            on_set=invalidate,
        )
        par(
            "duration_s",
            "parameter",
            10.0,
            "s",
            "Duration of the morphing",
            1e-3,
            1e6,
            on_set=invalidate,
        )
        for which, shape in (("from", (0.0, 0.8)), ("to", (1.0, 0.0))):
            par(
                f"{which}_sweep_ratio",
                "parameter",
                shape[0],
                "1",
                f"Sweep ratio lambda {which}",
                *SWEEP_RATIO_RANGE,
                on_set=invalidate,
            )
            par(
                f"{which}_span_ratio",
                "parameter",
                shape[1],
                "1",
                f"Span ratio xi {which}",
                *SPAN_RATIO_RANGE,
                on_set=invalidate,
            )

        self.choice("profile", PROFILES, "Progress profile (C2, C1, C0)", invalidate)

        for name, unit, text, attr in _OUTPUTS:
            self.real(
                name,
                "output",
                None,
                unit,
                text,
                getter=lambda a=attr: getattr(self._state(), a),
            )

    def output_block(self, names):
        """The requested outputs from one evaluation of the schedule (the getters' values)."""
        fields = [_FIELDS.get(n) for n in names]
        if None in fields:
            return None
        pick = operator.attrgetter(*fields)
        if len(fields) == 1:
            return lambda: [pick(self._state())]
        return lambda: pick(self._state())

    def _state(self):
        """The schedule's state at the current time, evaluated once per time and schedule."""
        schedule, at = self.schedule, self._at
        if at is None or at[0] != self.time_s or at[1] is not schedule:
            at = self._at = (self.time_s, schedule, schedule(self.time_s))
        return at[2]

    @property
    def schedule(self) -> MorphingSchedule:
        if self._schedule is None:
            v = self.values
            self._schedule = MorphingSchedule(
                v["start_time_s"],
                v["duration_s"],
                (v["from_sweep_ratio"], v["from_span_ratio"]),
                (v["to_sweep_ratio"], v["to_span_ratio"]),
                self.profile,
            )
        return self._schedule

    def check_parameters(self) -> None:
        self.schedule  # noqa: B018 (the schedule checks them together)

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        self._schedule = None
