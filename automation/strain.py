"""The off-going element's strain in an overlapping upshift, from the bench's signals only.

A tie-up: the on-coming element C2 already presses its discs while the off-going C1 still
holds, so both transmit torque and C1 is torn loose under load (paper section 3: "additional,
undesirable strain ... which can possibly damage clutch disks").  Neither element's torque
nor its slip is a bench signal, but both conditions are:

* C1 holds <=> the transmission still runs at the from-gear's ratio: w_in / w_out (the dyno
  speeds, Modbus) within :data:`RATIO_TOLERANCE` of the design ratio (the other elements of
  the from-gear stay engaged in a single-swap shift, so only C1 can let the ratio go);
* C2 presses its discs <=> its measured pressure (Modbus, or the TCU's pressure frames on CAN)
  is at or above ``contact_bar``, above the pressure its piston strokes at (the apply plateau
  that ``plateau_check`` measures: 1.437 bar on the good unit).

The tie-up time is the time both hold: per run of consecutive tied samples, from its first
sample to the first sample after it (each tied sample stands for the interval up to the next
one).  A run of one sample adds nothing: it is the ratio passing through the from-gear's value
while C2 pulls a flared input speed down, not a hold.  The figure is within one sampling
interval of the truth, so the sampler must be fast against the limit: the automation
(``automation.procedures.overlap_upshift``) reads Modbus every ~2 ms during the routine, the
in-process sweep (``bench_server.sweep.overlap``) takes every 1 ms cycle.  Both measure with
:class:`TieUp`: one definition.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the ratio check's +-0.2 %: the ratio of a gear whose elements all hold is exact to 1e-6
RATIO_TOLERANCE = 0.002
#: below this output speed the ratio means nothing
MIN_W_OUT_RAD_S = 1.0


@dataclass
class TieUp:
    """Accumulates the tie-up time of one shift, one sample at a time (:meth:`add`)."""

    ratio_from: float  #: design ratio w_in / w_out of the from-gear
    contact_bar: float  #: the on-coming element presses its discs at or above this
    seconds: float = 0.0  #: closed runs
    _run: tuple[float, int] | None = None  # the open run: its first sample's time, its samples
    _last_s: float = 0.0

    def tied(self, w_in_rad_s: float, w_out_rad_s: float, p_on_bar: float) -> bool:
        """Tell whether one sample is a tie-up: C1 holds the from-gear and C2 presses."""
        if abs(w_out_rad_s) < MIN_W_OUT_RAD_S or p_on_bar < self.contact_bar:
            return False
        return abs(w_in_rad_s / w_out_rad_s / self.ratio_from - 1.0) <= RATIO_TOLERANCE

    def add(self, t_s: float, w_in_rad_s: float, w_out_rad_s: float, p_on_bar: float) -> None:
        """Take one sample at time ``t_s`` (any clock, increasing)."""
        self._last_s = t_s
        run = self._run
        if self.tied(w_in_rad_s, w_out_rad_s, p_on_bar):
            self._run = (t_s, 1) if run is None else (run[0], run[1] + 1)
            return
        if run is not None and run[1] >= 2:
            self.seconds += t_s - run[0]
        self._run = None

    @property
    def ms(self) -> float:
        """The tie-up time so far in ms (to 1 ns: sums of clock steps carry rounding).

        A run still open counts up to its last sample.
        """
        run = self._run
        open_s = self._last_s - run[0] if run is not None and run[1] >= 2 else 0.0
        return round((self.seconds + open_s) * 1e3, 6)
