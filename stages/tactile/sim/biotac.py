"""A physically motivated model of the BioTac's outputs from a fingertip's contact state.

No simulator import: it maps, frame by frame at 100 Hz, what a contact does to the skin (normal
force, where on the pad, how far the skin is shifted tangentially over the core, whether it
slips) to the 19 electrode impedances (12-bit counts), PDC, PAC (22 samples per frame), TDC and
TAC. docs/biotac-model.md gives every modelling choice and its source.

The electrode impedance rises where the conductive fluid layer over an electrode thins (the skin
is pressed toward the core) and falls where the skin bulges away; the raw 12-bit counts move the
other way (they fall under compression), so impedance change = baseline - raw. A normal load
thins the layer under and around the contact. When the core moves tangentially against the
stuck skin, it advances into the skin on its leading side, where the skin is pulled tight and
the layer thins, and draws away from it on the trailing side, where fluid gathers and the skin
bulges.
The response saturates (the layer cannot get thinner than zero, and a bulge is bounded by the
fluid volume) and lags (the skin is viscoelastic).

Frames. The sensor frame is the one of docs/sources.md, BioTac: +x along the finger toward the
tip, y lateral, z < 0 on the pad. At a contact angle phi between the finger axis and the contact
surface, the contact normal (outward from the sensor) is n = (sin phi, 0, -cos phi) and the
contact lies on the tip where the skin surface has that normal. Tangential quantities are 2-D
vectors in the contact plane, in the basis (lateral = +y, distal = the in-plane direction toward
the tip); lengths in metres, forces in newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stages.tactile.electrodes import ELECTRODE_NORMALS, ELECTRODE_POS_MM

N_ELECTRODES = 19
PAC_PER_FRAME = 22
FRAME_S = 0.01
#: Electrode index pairs that swap under the lateral mirror y -> -y (1-based 1<->11, 2<->12, ...).
LATERAL_MIRROR = np.array([10, 11, 12, 13, 14, 15, 6, 8, 7, 9, 0, 1, 2, 3, 4, 5, 16, 17, 18])
CONTACT_RADIUS_MM = 5.5  # Lin, Fishel and Loeb (ICRA 2013): contact points project to 5.5 mm


@dataclass
class BioTacParams:
    """Constants of the model; the defaults are calibrated to the sensor facts of
    docs/sources.md, BioTac."""

    # skin and fluid mechanics
    indent_mm_per_n: float = 1.0 / 3.0  # the skin's normal compliance: the testbed's fingertip
    #                                     contact of 3000 N/m squeezes 5 N to about 1.7 mm
    spread_mm: float = 5.5            # radius of the thinned patch around the contact
    facing_power: float = 2.0         # electrodes turned away from the contact feel less
    shear_gain: float = 1.1           # leading-side thinning per mm of skin shift
    shear_spread_mm: float = 5.0
    shear_force_scale_n: float = 2.0  # skin engagement grows with the normal load
    shift_carry: float = 0.35         # the pressed patch moves with the skin by this fraction
    # impedance response (counts): nearly proportional to the thinning until the skin bottoms
    # out on the core, then flat (docs/sources.md, BioTac 3: the counts fall 180-370 per N over
    # 2-5 N while the largest change stays under about 1,500 counts up to 10.5 N)
    compress_max: float = 1500.0      # the change when the fluid layer is pressed out
    layer_mm: float = 1.5             # thinning at which the skin bottoms out on the core
    knee_power: float = 6.0           # how sharply it bottoms out (a larger power: a harder stop)
    bulge_max: float = 420.0          # a bulge is bounded by the fluid volume
    bulge_scale_mm: float = 0.8
    # viscoelastic lag: a fast part and a slow part with time constant tau
    fast_fraction: float = 0.7
    lag_tau_s: float = 0.08
    # noise and drift (counts): rest noise is an AR(1) process at 100 Hz (docs/sources.md,
    # BioTac 3: std 5.0-5.9 counts, lag-1 autocorrelation 0.46-0.56)
    noise_std: float = 5.5            # stationary standard deviation
    noise_lag1: float = 0.5           # correlation of one 10 ms sample with the next
    drift_std_per_s: float = 0.15
    # non-idealities a real BioTac has (docs/biotac-model.md, "Non-idealities"); 0 turns each
    # off. The rest level a contact leaves behind: when a contact ends, each electrode's rest
    # level moves to a new offset N(0, drift_counts^2) from its pristine baseline (through the
    # skin's lag) and stays there until the next release. docs/sources.md, BioTac 3: an unloaded
    # finger sits 50-400 counts from a baseline taken earlier in the session, while a no-contact
    # recording's noise holds no slow drift (std 5.0-5.9, lag-1 0.46-0.56): the offsets come with
    # the contacts, not with time. 209 puts the median |offset| at 141, the geometric middle of
    # 50-400, and the middle half of them inside it.
    drift_counts: float = 0.0
    # the fluid pressure inflates the skin everywhere: counts rise on every electrode by this
    # much per newton of pressure (docs/sources.md, BioTac 3: no electrode rises by more than
    # 50 counts per N under a normal press, which bounds it)
    pressure_coupling_counts_per_n: float = 0.0
    # fluid pressure: 100 Pa per count, contact area ~1.5 cm^2
    pdc_pa_per_count: float = 100.0
    pdc_area_m2: float = 1.5e-4
    pdc_max_count: float = 900.0
    pdc_noise_std: float = 2.0
    # vibration: 2 Pa per count, broadband bursts while slipping
    pac_noise_std: float = 3.0
    pac_counts_per_mm_s: float = 1.5
    # temperature
    tdc_noise_std: float = 1.0
    tac_noise_std: float = 2.0


@dataclass
class SensorInstance:
    """What differs from one physical sensor to another, and from session to session."""

    baseline: np.ndarray          # (19,) electrode counts at rest
    gain: np.ndarray              # (19,) per-electrode sensitivity factor
    pdc0: float
    pac0: float
    tdc0: float
    tac0: float
    contact_offset_mm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: the rest level's offset (counts, (19,)) the sensor's last contact left: a trial that
    #: is not the session's first starts where the previous trial's release put it
    rest_offset: np.ndarray = field(default_factory=lambda: np.zeros(N_ELECTRODES))
    #: where the next release puts it (counts, (19,)), when a recording chains its trials (the
    #: next trial starts there); None: the model draws it
    rest_after: np.ndarray | None = None

    @classmethod
    def draw(cls, rng: np.random.Generator) -> SensorInstance:
        """A new sensor: baselines of 2,000-3,300 counts (docs/sources.md, BioTac 3), gains
        within 10 %."""
        return cls(
            baseline=rng.uniform(2000.0, 3300.0, N_ELECTRODES),
            gain=rng.uniform(0.9, 1.1, N_ELECTRODES),
            pdc0=float(rng.uniform(1850.0, 2150.0)),
            pac0=float(rng.uniform(2000.0, 2100.0)),
            tdc0=float(rng.uniform(2500.0, 2800.0)),
            tac0=float(rng.uniform(1950.0, 2150.0)),
        )

    def for_session(self, rng: np.random.Generator) -> SensorInstance:
        """The same sensor on another day: baseline drift and gain changes of a few percent."""
        return SensorInstance(
            baseline=self.baseline + rng.normal(0.0, 25.0, N_ELECTRODES),
            gain=self.gain * rng.normal(1.0, 0.03, N_ELECTRODES),
            pdc0=self.pdc0 + float(rng.normal(0.0, 15.0)),
            pac0=self.pac0,
            tdc0=self.tdc0 + float(rng.normal(0.0, 10.0)),
            tac0=self.tac0,
            contact_offset_mm=self.contact_offset_mm.copy(),
            rest_offset=self.rest_offset.copy(),
            rest_after=None if self.rest_after is None else self.rest_after.copy(),
        )


def contact_frame(contact_angle: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normal, lateral, distal) unit vectors of the contact plane in the sensor frame."""
    n = np.array([math.sin(contact_angle), 0.0, -math.cos(contact_angle)])
    lateral = np.array([0.0, 1.0, 0.0])
    distal = np.array([math.cos(contact_angle), 0.0, math.sin(contact_angle)])
    return n, lateral, distal


def _soft(x: np.ndarray, scale: float, limit: float) -> np.ndarray:
    return limit * np.tanh(x / scale)


def electrode_deformation(
    params: BioTacParams,
    contact_angle: float,
    normal_force: np.ndarray | float,
    core_shift_m: np.ndarray,
    contact_offset_mm: np.ndarray,
) -> np.ndarray:
    """Thinning of the fluid layer over each electrode (mm; negative = bulge), instantaneous.

    Vectorised over frames: ``normal_force`` (n,) N and ``core_shift_m`` (n, 2), the core's
    tangential displacement against the stuck skin (lateral, distal) in metres, give (n, 19);
    scalars and (2,) give (19,). ``contact_offset_mm`` moves the contact on the pad (a regrasp
    never lands on the same spot).
    """
    force = np.atleast_1d(np.asarray(normal_force, dtype=float))
    shift_mm = np.atleast_2d(np.asarray(core_shift_m, dtype=float)) * 1000.0
    n, lat, dist = contact_frame(contact_angle)
    centre = CONTACT_RADIUS_MM * n + contact_offset_mm[0] * lat + contact_offset_mm[1] * dist
    r = ELECTRODE_POS_MM - centre
    u = np.stack([r @ lat, r @ dist], axis=1)  # in-plane offsets of the electrodes (mm), (19, 2)
    facing = np.clip(ELECTRODE_NORMALS @ n, 0.0, None) ** params.facing_power
    loaded = force > 0.0
    f = np.where(loaded, force, 0.0)
    # normal load: a pressed patch as deep as the skin's compliance makes it, carried partly
    # along with the skin (which moves against the core opposite to the core's shift); the
    # layer's bottoming out is in impedance_change
    depth = params.indent_mm_per_n * f
    v = u[None, :, :] + params.shift_carry * shift_mm[:, None, :]
    press = depth[:, None] * np.exp(-(v * v).sum(2) / (2.0 * params.spread_mm**2))
    # tangential shift: the core's leading side thins, its trailing side bulges
    engage = 1.0 - np.exp(-f / params.shear_force_scale_n)
    along = shift_mm @ u.T / params.shear_spread_mm
    shear = params.shear_gain * engage[:, None] * along * np.exp(
        -(u * u).sum(1) / (2.0 * params.shear_spread_mm**2))[None, :]
    out = np.where(loaded[:, None], facing[None, :] * (press + shear), 0.0)
    return out[0] if np.ndim(normal_force) == 0 else out


def _bottom_out(x: np.ndarray, power: float) -> np.ndarray:
    """x / (1 + x^power)^(1/power) for x >= 0: x for small x, 1 for large, a knee at 1."""
    return x / (1.0 + x**power) ** (1.0 / power)


def impedance_change(params: BioTacParams, deformation_mm: np.ndarray) -> np.ndarray:
    """Counts from thinning: a rise nearly proportional to the thinning that stops where the
    skin bottoms out on the core; a smaller, bounded fall for a bulge."""
    d = np.asarray(deformation_mm, dtype=float)
    thin = np.clip(d, 0.0, None) / params.layer_mm
    return np.where(
        d >= 0.0,
        params.compress_max * _bottom_out(thin, params.knee_power),
        _soft(d, params.bulge_scale_mm, params.bulge_max),
    )


class BioTacModel:
    """Streams sensor frames for one fingertip: call :meth:`frame` once per 10 ms.

    The state carries the viscoelastic lag, the slow baseline drift and the noise generator, so
    one instance serves one sensor through one trial (or a whole session).
    """

    def __init__(self, sensor: SensorInstance, contact_angle: float, rng: np.random.Generator,
                 params: BioTacParams | None = None):
        self.p = params or BioTacParams()
        self.sensor = sensor
        self.contact_angle = contact_angle
        self.rng = rng
        self.slow = np.zeros(N_ELECTRODES)
        self.slow_pdc = 0.0
        self.drift = np.zeros(N_ELECTRODES)
        # the rest noise's AR(1) state, drawn from its stationary distribution
        self.noise = rng.normal(0.0, self.p.noise_std, N_ELECTRODES)
        # the rest level a contact leaves: where it goes (target), where the lag has it, whether
        # the last frame was in contact; its own random stream (spawned, so the other streams
        # are the same with and without it)
        self.residual_target = np.array(sensor.rest_offset, dtype=float)
        self.residual = self.residual_target.copy()
        self.was_in_contact = False
        self.next_rest = None if sensor.rest_after is None else np.array(sensor.rest_after, float)
        self.residual_rng = (np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])
                             if self.p.drift_counts > 0.0 else None)

    def frames(self, normal_force: np.ndarray, core_shift_m: np.ndarray,
               slip_speed: np.ndarray, in_contact: np.ndarray) -> dict[str, np.ndarray]:
        """Consecutive 100 Hz samples at once: (n,) inputs (``core_shift_m`` (n, 2)) give
        electrodes (n, 19), pdc (n,), pac (n, 22), tdc (n,), tac (n,) as int16 counts."""
        p, s = self.p, self.sensor
        contact = np.asarray(in_contact, dtype=bool)
        force = np.where(contact, np.asarray(normal_force, dtype=float), 0.0)
        slip = np.where(contact, np.asarray(slip_speed, dtype=float), 0.0)
        n = len(force)
        deform = electrode_deformation(p, self.contact_angle, force,
                                       np.asarray(core_shift_m, dtype=float).reshape(n, 2),
                                       s.contact_offset_mm)
        inst = impedance_change(p, deform) * s.gain
        pressure = force / p.pdc_area_m2 / p.pdc_pa_per_count
        pdc_inst = p.pdc_max_count * np.tanh(pressure / p.pdc_max_count)
        # viscoelastic lag: y = fast * x + (1 - fast) * lowpass(x, tau)
        a = 1.0 - math.exp(-FRAME_S / p.lag_tau_s)
        slow = np.empty_like(inst)
        slow_pdc = np.empty(n)
        # rest noise: AR(1), x_k = rho x_(k-1) + sqrt(1 - rho^2) std e_k (stationary std = std)
        rho = p.noise_lag1
        innov = self.rng.normal(0.0, p.noise_std * math.sqrt(1.0 - rho * rho), (n, N_ELECTRODES))
        noise = np.empty_like(inst)
        y, yp, z = self.slow, self.slow_pdc, self.noise
        for k in range(n):
            y = y + a * (inst[k] - y)
            yp = yp + a * (pdc_inst[k] - yp)
            z = rho * z + innov[k]
            slow[k], slow_pdc[k], noise[k] = y, yp, z
        self.slow, self.slow_pdc, self.noise = y, yp, z
        change = p.fast_fraction * inst + (1.0 - p.fast_fraction) * slow
        if p.pressure_coupling_counts_per_n:
            # the pressure's force (N): its PDC change (as below) x Pa per count x the area
            pdc_change = p.fast_fraction * pdc_inst + (1 - p.fast_fraction) * slow_pdc
            change = change - (p.pressure_coupling_counts_per_n * s.gain[None, :]
                               * (pdc_change * p.pdc_pa_per_count * p.pdc_area_m2)[:, None])
        steps = self.rng.normal(0.0, p.drift_std_per_s * math.sqrt(FRAME_S), (n, N_ELECTRODES))
        drift = self.drift + np.cumsum(steps, axis=0)
        self.drift = drift[-1]
        # raw counts fall as the impedance rises: a BioTac's electrodes rest at 2,000-3,300
        # counts and drop toward a few hundred under load (docs/sources.md, BioTac 3: raw values
        # span about 260-3,470), so the impedance change is baseline - raw
        e = s.baseline + drift - change + noise + self._residual(contact)
        pdc = (s.pdc0 + p.fast_fraction * pdc_inst + (1 - p.fast_fraction) * slow_pdc
               + self.rng.normal(0.0, p.pdc_noise_std, n))
        burst = p.pac_counts_per_mm_s * slip * 1000.0
        pac = (s.pac0 + self.rng.normal(0.0, p.pac_noise_std, (n, PAC_PER_FRAME))
               + burst[:, None] * self.rng.normal(0.0, 1.0, (n, PAC_PER_FRAME)))
        tdc = s.tdc0 + self.rng.normal(0.0, p.tdc_noise_std, n)
        tac = s.tac0 + self.rng.normal(0.0, p.tac_noise_std, n)

        def counts(x: np.ndarray) -> np.ndarray:
            return np.clip(np.rint(x), 0, 4095).astype(np.int16)

        return {"electrodes": counts(e), "pdc": counts(pdc), "pac": counts(pac),
                "tdc": counts(tdc), "tac": counts(tac)}

    def _residual(self, contact: np.ndarray) -> np.ndarray | float:
        """Each frame's rest-level offset (counts, (n, 19)): at every release (a frame out of
        contact after one in contact) a new target N(0, drift_counts^2) per electrode, which
        the level follows through the skin's lag; 0.0 when the non-ideality is off."""
        if self.residual_rng is None:
            return 0.0
        a = 1.0 - math.exp(-FRAME_S / self.p.lag_tau_s)
        out = np.empty((len(contact), N_ELECTRODES))
        target, level, was = self.residual_target, self.residual, self.was_in_contact
        for k, now in enumerate(contact.tolist()):
            if was and not now:
                if self.next_rest is not None:          # the recording's chain, once
                    target, self.next_rest = self.next_rest, None
                else:
                    target = self.residual_rng.normal(0.0, self.p.drift_counts, N_ELECTRODES)
            level = level + a * (target - level)
            out[k] = level
            was = now
        self.residual_target, self.residual, self.was_in_contact = target, level, was
        return out

    def frame(self, normal_force: float, core_shift_m: np.ndarray, slip_speed: float,
              in_contact: bool = True) -> dict[str, np.ndarray | int]:
        """One 100 Hz sample (a real-time stream): electrodes (19,), pdc, pac (22,), tdc, tac."""
        out = self.frames(np.array([normal_force]), np.asarray(core_shift_m).reshape(1, 2),
                          np.array([slip_speed]), np.array([in_contact]))
        return {"electrodes": out["electrodes"][0], "pdc": int(out["pdc"][0]),
                "pac": out["pac"][0], "tdc": int(out["tdc"][0]), "tac": int(out["tac"][0])}
