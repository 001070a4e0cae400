"""The tick's sample: what each tick sends pickd (messages.tick_dtype), kept as the tick learns it
(fill) and packed once the loop knows the tick's timing (pack): one struct and one concatenation,
nothing else allocated per tick."""

from __future__ import annotations

import numpy as np

from daemon.rt import messages as m
from daemon.rt.executor import Phase, Setpoint
from daemon.rt.steps import RtRun
from hal import JointState

_PHASE_INDEX = {p: i for i, p in enumerate(Phase)}


class TickSample:
    def __init__(self, dof: int):
        self._zero = np.zeros(dof)
        self._header = m.TICK_HEADER
        self._sp = Setpoint(self._zero, self._zero, self._zero, 0, Phase.DONE)
        self._st = (self._zero, self._zero, np.zeros(dof, dtype=np.int64), 0.0, None)
        self._sample = (-1, -1, 0, _PHASE_INDEX[Phase.DONE], 0)

    def fill(self, run: RtRun | None, sp: Setpoint | None, st: JointState | None, at_rest: bool) -> None:
        """This tick's setpoint and state (None: keep the last one's)."""
        if sp is not None:
            self._sp = sp
        if st is not None:
            flags = m.HAS_STATE | (m.IN_POSITION if st.in_position else 0) | (m.MOVING if st.moving else 0)
            ref = st.reference_rad
            if ref is not None:
                flags |= m.HAS_REFERENCE
            if at_rest:
                flags |= m.AT_REST
            self._st = (st.position_rad, st.velocity_rad_s, st.counts, st.hardware_time_s, ref)
        else:
            flags = 0
        segment, phase = (
            (self._sp.segment, _PHASE_INDEX[self._sp.phase])
            if run is None
            else (run.executor.segment, _PHASE_INDEX[run.executor.phase])
        )
        self._sample = (-1 if run is None else run.run_id, -1 if run is None else run.seq, segment, phase, flags)

    def pack(
        self,
        deadline_ns: int,
        wake_ns: int,
        end_ns: int,
        ticks: int,
        missed: int,
        overruns: int,
        dropped: int,
        hold_rad: np.ndarray | None,
    ) -> bytes:
        sp, (q, v, counts, hw_time_s, ref) = self._sp, self._st
        header = self._header.pack(
            deadline_ns, wake_ns, end_ns - wake_ns, ticks, missed, overruns, dropped, *self._sample, hw_time_s
        )
        vectors = np.concatenate(
            (
                sp.position_rad,
                sp.velocity_rad_s,
                sp.acceleration_rad_s2,
                self._zero if hold_rad is None else hold_rad,
                q,
                v,
                self._zero if ref is None else ref,
            )
        )
        return header + vectors.tobytes() + counts.astype(np.int64, copy=False).tobytes()
