"""What a scenario says about its sensors: plain, frozen data (no MuJoCo, no kernels).

The defaults are the data sheets': a Kinect v2 (the paper's sensor, Sec. IV: 512 x 424 px,
70.6 x 60 deg, 0.5-4.5 m, 30 Hz, t_acq = 0.03 s) and a 2D safety laser scanner like the common
industrial ones (275 deg, 0.5 deg, 5.5 m protective range, ~30 Hz, 0.2 m above the floor).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Faults:
    """A sensor's imperfections (all off by default); random draws come from the run's
    generator in a fixed order: frame drop, latency jitter, noise, dropout.

    Attributes:
        noise_std_at_1m_m: camera: k in sigma(z) = k z^2 [m]; scanner: sigma [m] at any range.
        dropout_prob: probability that a return is lost (NaN: nothing known along that ray).
        frame_drop_prob: probability that a whole frame is lost.
        latency_jitter_s: extra delivery delay drawn uniformly in [0, latency_jitter_s] [s].
        outages_s: (start, end) windows [s] in which the sensor delivers nothing.
    """

    noise_std_at_1m_m: float = 0.0
    dropout_prob: float = 0.0
    frame_drop_prob: float = 0.0
    latency_jitter_s: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class RaySpec:
    """What every sensor has: a name, a range, a frame rate and latency, and faults.

    Attributes:
        name: unique within a scenario.
        max_range_m: returns beyond this [m] are no return.
        rate_hz: frames per second [Hz].
        latency_s: capture to usable [s] (the paper's t_acq for the Kinect).
        faults: the sensor's imperfections.
    """

    name: str = "sensor"
    max_range_m: float = 5.0
    rate_hz: float = 30.0
    latency_s: float = 0.03
    faults: Faults = field(default_factory=Faults)


@dataclass(frozen=True)
class CameraSpec(RaySpec):
    """A depth camera (defaults: Kinect v2, the paper's sensor, at the cell's calibrated pose)."""

    name: str = "camera"
    max_range_m: float = 4.5
    pos_m: tuple[float, float, float] = (-0.6, -0.3, 2.3)
    target_m: tuple[float, float, float] = (1.5, 0.0, 0.5)
    width_px: int = 512
    height_px: int = 424
    fov_x_deg: float = 70.6
    fov_y_deg: float = 60.0
    min_range_m: float = 0.5

    kind = "camera"


@dataclass(frozen=True)
class ScannerSpec(RaySpec):
    """A 2D safety laser scanner in a horizontal plane."""

    name: str = "scanner"
    max_range_m: float = 5.5
    pos_m: tuple[float, float] = (0.0, 0.0)
    height_m: float = 0.2
    heading_deg: float = 0.0
    fov_deg: float = 275.0
    resolution_deg: float = 0.5

    kind = "scanner"


SensorSpec = CameraSpec | ScannerSpec
