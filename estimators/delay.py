"""The sensors' second-order delay as a discrete filter, and its causal inverse (numpy only).

The soft sensors follow their strain through a second-order delay (paper eq. 5),
``eps_d'' + 2 zeta omega_n eps_d' + omega_n^2 eps_d = omega_n^2 eps``: at the frequencies a controller
moves the leg (0.3-1 Hz, around the delay's resonance omega_n / 2 pi ~ 0.57 Hz) the readings lag the
joint by 25-125 deg and over-read it by up to 1.7x. A network that maps a window of readings to the
angle has to invert that from data, and babbling hardly holds those frequencies.

The alternative here splits the job. The proprioception net learns the *delayed* angle
``q_d = H(q)``, where H is the nominal delay as a discrete filter: a near-static map of the readings
(they are a static function of each sensor's delayed strain), which babbling covers well. The
estimate is then ``F(q_d_hat)``, with ``F = H^-1 L`` the nominal inverse times a low-pass ``L`` that
keeps it causal and proper:

    L(s) = (1 + lead s) / (1 + tau s)^3

``lead`` = 0 is a plain third-order low-pass (lag ~ 3 tau at low frequency); ``lead`` = 3 tau removes
its low-frequency lag (zero group delay at 0 Hz), and a larger lead also cancels the lag of the
readings' own low-pass (a second-order Butterworth at ``cutoff_hz`` has a group delay of
sqrt(2) / (2 pi cutoff_hz) at 0 Hz, 75 ms at 3 Hz), at the price of overshoot near 1 / tau and a larger
high-frequency gain ``lead / (omega_n^2 tau^3)`` on the net's noise. Both filters are discretised with
the bilinear (Tustin) transform, prewarped at omega_n, so that ``F(H(q)) = L(q)`` holds exactly
in discrete time: whatever the net gets right about ``q_d``, the estimate gets right about ``q``,
at every frequency.

Filters run along the first axis of (T, J) arrays, one independent filter per column, from rest at
the first sample (the estimator's windows are padded the same way).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def bilinear(
    num: np.ndarray, den: np.ndarray, dt: float, prewarp: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Tustin discretisation of ``num(s) / den(s)`` (coefficients, highest power first).

    ``s = k (1 - z^-1) / (1 + z^-1)`` with ``k = 2 / dt``, or ``w / tan(w dt / 2)`` when prewarped at
    ``w`` rad/s (the continuous and discrete responses then agree exactly at ``w``).

    Returns:
        (b, a): coefficients of z^0, z^-1, ... of numerator and denominator, normalised to a[0] = 1.
    """
    num, den = np.atleast_1d(np.asarray(num, float)), np.atleast_1d(np.asarray(den, float))
    n = max(len(num), len(den)) - 1
    k = 2.0 / dt if prewarp is None else prewarp / np.tan(prewarp * dt / 2.0)

    def substitute(coeffs: np.ndarray) -> np.ndarray:
        out = np.zeros(n + 1)
        degree = len(coeffs) - 1
        for i, c in enumerate(coeffs):
            power = degree - i  # c s^power -> c k^power (1 - z^-1)^power (1 + z^-1)^(n - power)
            term = np.array([1.0])
            for _ in range(power):
                term = np.convolve(term, [1.0, -1.0])
            for _ in range(n - power):
                term = np.convolve(term, [1.0, 1.0])
            out += c * k**power * term
        return out

    b, a = substitute(num), substitute(den)
    if a[0] == 0:
        raise ValueError("the discretised denominator has a zero leading coefficient")
    return b / a[0], a / a[0]


def butterworth2(cutoff_hz: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Second-order Butterworth low-pass, Tustin-discretised and prewarped at the cutoff (as
    ``scipy.signal.butter(2, cutoff_hz, fs=1 / dt)``)."""
    wc = 2 * np.pi * cutoff_hz
    return bilinear([wc * wc], [1.0, np.sqrt(2.0) * wc, wc * wc], dt, prewarp=wc)


class IIRFilter:
    """A discrete filter ``b / a`` on every column of a (T, J) signal, batch or one sample at a time.

    Both modes start from rest at the first sample (the steady state of a constant input equal to it),
    so :meth:`filter` of a whole signal equals :meth:`step` called on each row after :meth:`reset`.
    """

    def __init__(self, b: np.ndarray, a: np.ndarray) -> None:
        self.b, self.a = np.asarray(b, float), np.asarray(a, float)
        if self.a[0] != 1.0 or len(self.a) != len(self.b):
            raise ValueError("filter coefficients must be normalised (a[0] = 1) and of equal length")
        self.order = len(self.a) - 1
        self.dc_gain = float(self.b.sum() / self.a.sum())
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next sample starts from rest."""
        self._x: np.ndarray | None = None  # (order, J) past inputs, newest first
        self._y: np.ndarray | None = None  # (order, J) past outputs, newest first

    def step(self, x: np.ndarray, jump: float = 0.0) -> np.ndarray:
        """Filter one sample (J,) and return the output (J,); ``jump`` as in :meth:`filter`."""
        x = np.asarray(x, float)
        if self._x is None:
            self._x, self._y = self._rest(x)
        return self._run(x[None], self._x, self._y, np.array([float(jump)]))[0]

    def filter(self, x: np.ndarray, jump: float | np.ndarray = 0.0, where: np.ndarray | None = None) -> np.ndarray:
        """Filter a whole (T, J) signal from rest (the streaming state is untouched).

        With ``jump`` > 0, the part of a sample's step off the straight line through the two previous
        inputs beyond ``jump`` passes with the filter's DC gain, not its high-frequency gain
        (:func:`shift_excess`), at every sample or, with ``where`` ((T,) bool), at those marked; the rest
        is filtered as usual. ``jump`` may also be a (T,) array, one limit per sample (0: none there).
        """
        x = np.asarray(x, float)
        out = np.empty_like(x)
        marked = np.ones(len(x), bool) if where is None else np.asarray(where, bool)
        if marked.shape != (len(x),):
            raise ValueError(f"where must have shape ({len(x)},) (one flag per sample), got {marked.shape}")
        limits = np.broadcast_to(np.asarray(jump, float), (len(x),)) if np.ndim(jump) == 0 else np.asarray(jump, float)
        if limits.shape != (len(x),) or not np.all(np.isfinite(limits) & (limits >= 0)):
            raise ValueError(
                f"jump must be a number >= 0 or ({len(x)},) of them (one per sample), got {np.shape(jump)}"
            )
        if len(x):
            px, py = self._rest(x[0])
            out = self._run(x, px, py, np.where(marked, limits, 0.0))
        return out

    def _rest(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(order, J) input and output histories at rest at ``x0``."""
        return np.repeat(x0[None], self.order, axis=0), np.repeat(self.dc_gain * x0[None], self.order, axis=0)

    def _run(self, x: np.ndarray, px: np.ndarray, py: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """Outputs of (L, J) samples from the histories ``px``, ``py`` ((order, J), newest first), which
        are moved on in place; :func:`shift_excess` applies before each sample whose ``limits`` ((L,) jump
        limits) is > 0.

        The recursion runs in plain Python floats, one column at a time: numpy's cost per call, not the
        arithmetic, is what a sample costs (about 9 us per sample as numpy calls, 1 us so). It is the
        float64 arithmetic of :func:`shift_excess` and of ``b[0] x + sum_i b[i] px[i-1] - sum_i a[i] py[i-1]``
        summed term by term, as :class:`estimators.framework.EstimatorBatch`'s vectorised step sums it, so both
        give the same numbers (``tests/estimators/test_delay.py`` holds it against numpy's direct form)."""
        lims = np.asarray(limits, float).tolist()
        if any(v > 0 for v in lims) and self.order < 2:
            raise ValueError(f"shift_excess needs a filter of order >= 2, got order {self.order}")
        out = np.empty(x.shape)
        b0, bs, as_ = float(self.b[0]), self.b[1:].tolist(), self.a[1:].tolist()
        terms = list(zip(bs, as_, strict=True))
        dc = self.dc_gain
        for j in range(x.shape[1]):
            hx, hy, col = px[:, j].tolist(), py[:, j].tolist(), x[:, j].tolist()
            res = [0.0] * len(col)
            for t, v in enumerate(col):
                lim = lims[t]
                if lim > 0:
                    d2 = v - (2.0 * hx[0] - hx[1])
                    excess = d2 - min(max(d2, -lim), lim)
                    hx = [h + excess for h in hx]
                    hy = [h + dc * excess for h in hy]
                bx = ay = 0.0
                for (bi, ai), hxi, hyi in zip(terms, hx, hy):  # noqa: B905 (equal lengths: the filter's order)
                    bx += bi * hxi
                    ay += ai * hyi
                y = b0 * v + bx - ay
                res[t] = y
                if hx:
                    hx = [v, *hx[:-1]]
                    hy = [y, *hy[:-1]]
            out[:, j] = res
            px[:, j], py[:, j] = hx, hy
        return out


def shift_excess(x: np.ndarray, px: np.ndarray, py: np.ndarray, jump: float, dc_gain: float) -> np.ndarray:
    """Shift a filter's memory so that the new sample ``x`` steps at most ``jump`` off the straight line
    through the two previous inputs; returns the shift (the excess), in place on ``px`` and ``py``.

    ``px`` and ``py`` are (..., order, J) histories, newest first, of inputs and outputs (order >= 2).
    Adding a constant ``e`` to a linear filter's whole input history adds ``dc_gain * e`` to its whole
    output history and leaves its recursion consistent; after the shift the filter sees a signal whose
    second difference is ``x``'s clipped to ``[-jump, jump]``, and the excess reaches the output with the
    DC gain at once instead of the high-frequency gain.
    """
    if px.shape[-2] < 2:
        raise ValueError(f"shift_excess needs a filter of order >= 2, got order {px.shape[-2]}")
    d2 = x - (2.0 * px[..., 0, :] - px[..., 1, :])
    excess = d2 - np.clip(d2, -jump, jump)
    px += excess[..., None, :]
    py += dc_gain * excess[..., None, :]
    return excess


@dataclass(frozen=True)
class DelayInverse:
    """The nominal sensor delay H and its causal inverse F = H^-1 L (see the module docstring).

    Attributes:
        zeta: Damping ratio of the sensors' delay.
        omega_n: Natural frequency of the sensors' delay [rad/s].
        tau: Time constant of the inverse's low-pass [s].
        lead: Lead of the inverse's low-pass [s], in [0, 1].
        dt: Sample interval [s].
        cutoff_hz: Cutoff of the readings' causal low-pass (second-order Butterworth), part of what the
            net learns (``H`` = delay then low-pass) but not inverted (its inverse would amplify the
            noise up to the Nyquist frequency); 0 leaves it out of ``H``.
        cut_hz: Centre [Hz] of a peaking cut ``E`` after the inverse (``F = E H^-1 L``), for a net that
            over-reads its target near there; 0: none (:func:`peaking_cut`).
        cut_db: Depth of that cut [dB], <= 0.
        cut_q: Its quality factor (centre over bandwidth), > 0.
    """

    zeta: float
    omega_n: float
    tau: float
    lead: float
    dt: float = 0.1
    cutoff_hz: float = 0.0
    cut_hz: float = 0.0
    cut_db: float = 0.0
    cut_q: float = 1.0

    def __post_init__(self) -> None:
        for name in ("zeta", "omega_n", "tau", "dt"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"delay inverse {name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.lead <= 1.0:
            raise ValueError(f"delay inverse lead must lie in [0, 1] s, got {self.lead}")
        if not 0 <= self.cutoff_hz < 0.5 / self.dt:
            raise ValueError(f"delay inverse cutoff_hz must lie in [0, {0.5 / self.dt:g}) Hz, got {self.cutoff_hz}")
        if not 0 <= self.cut_hz < 0.5 / self.dt:
            raise ValueError(f"delay inverse cut_hz must lie in [0, {0.5 / self.dt:g}) Hz, got {self.cut_hz}")
        if not (np.isfinite(self.cut_db) and self.cut_db <= 0):
            raise ValueError(f"delay inverse cut_db must be a number <= 0 (a cut), got {self.cut_db}")
        if not (np.isfinite(self.cut_q) and self.cut_q > 0):
            raise ValueError(f"delay inverse cut_q must be positive, got {self.cut_q}")

    def delay(self) -> IIRFilter:
        """The nominal sensor H (delay, then the readings' low-pass): what the net is trained to output."""
        w = self.omega_n
        b, a = bilinear([w * w], [1.0, 2 * self.zeta * w, w * w], self.dt, prewarp=w)
        if self.cutoff_hz > 0:
            bb, ba = butterworth2(self.cutoff_hz, self.dt)
            b, a = np.convolve(b, bb), np.convolve(a, ba)
        return IIRFilter(b, a)

    def inverse(self) -> IIRFilter:
        """F = H^-1 L, applied to the net's output."""
        w, t = self.omega_n, self.tau
        h_inv = np.array([1.0 / w**2, 2 * self.zeta / w, 1.0])
        num = np.convolve(h_inv, [self.lead, 1.0])
        den = np.convolve(np.convolve([t, 1.0], [t, 1.0]), [t, 1.0])
        return self._with_cut(*bilinear(num, den, self.dt, prewarp=w))

    def _with_cut(self, b: np.ndarray, a: np.ndarray) -> IIRFilter:
        if self.cut_hz > 0 and self.cut_db < 0:
            cb, ca = peaking_cut(self.cut_hz, self.cut_db, self.cut_q, self.dt)
            b, a = np.convolve(b, cb), np.convolve(a, ca)
        return IIRFilter(b, a)

    def lowpass(self) -> IIRFilter:
        """What a perfect net's estimate is, ``F(H(q))``: L, then the readings' low-pass if in H, then the
        peaking cut if there is one."""
        t = self.tau
        den = np.convolve(np.convolve([t, 1.0], [t, 1.0]), [t, 1.0])
        b, a = bilinear([self.lead, 1.0], den, self.dt, prewarp=self.omega_n)
        if self.cutoff_hz > 0:
            bb, ba = butterworth2(self.cutoff_hz, self.dt)
            b, a = np.convolve(b, bb), np.convolve(a, ba)
        return self._with_cut(b, a)


def peaking_cut(centre_hz: float, depth_db: float, q: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """A second-order peaking filter of unit gain at 0 Hz and at high frequency, ``depth_db`` at
    ``centre_hz`` (a cut for ``depth_db`` < 0), Tustin-discretised and prewarped at the centre:

        E(s) = (s^2 + (A / Q) w0 s + w0^2) / (s^2 + w0 s / (A Q) + w0^2),  A = 10^(depth_db / 40)

    (the analogue prototype of the audio equaliser's peaking biquad). Below the centre a cut lags and
    above it leads; at the centre its phase is 0, and away from the band its gain returns to 1.
    """
    w0 = 2 * np.pi * centre_hz
    amp = 10.0 ** (depth_db / 40.0)
    return bilinear([1.0, amp * w0 / q, w0 * w0], [1.0, w0 / (amp * q), w0 * w0], dt, prewarp=w0)


def delay_model(config) -> DelayInverse:
    """The :class:`DelayInverse` of an :class:`estimators.config.EstimatorConfig` (its ``delay_*``,
    ``inverse_*`` and ``sample_dt`` fields)."""
    return DelayInverse(
        float(config.delay_zeta),
        float(config.delay_omega_n),
        float(config.inverse_tau),
        float(config.inverse_lead),
        float(config.sample_dt),
        float(config.delay_cutoff_hz),
        float(config.inverse_cut_hz),
        float(config.inverse_cut_db),
        float(config.inverse_cut_q),
    )
