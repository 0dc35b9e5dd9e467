"""Straightforward formulations of the ground truth, the oracles of tests/test_ground_truth.py."""

# moved from safety_sim/ground_truth.py
def human_capsules_reference(
    model: mujoco.MjModel, data: mujoco.MjData, geoms: NDArray[np.int_]
) -> Capsules:
    """The straightforward formulation of :func:`human_capsules` (the tests compare them)."""
    sel = _as_slice(geoms)
    centre = data.geom_xpos[sel]
    axis = data.geom_xmat[sel][:, 2::3]  # the third column of each rotation matrix
    size = model.geom_size[sel]
    half = size[:, 1:2]
    return Capsules(centre - half * axis, centre + half * axis, size[:, 0].copy())




def footprint_distance_reference(capsules: Capsules, circle: WorkspaceCircle) -> float:
    """The straightforward formulation of :func:`footprint_distance`."""
    d = _point_segment_distance_xy(circle.center_xy_m, capsules.a_m[:, :2], capsules.b_m[:, :2])
    return float(np.min(d - capsules.radius_m) - circle.radius_m)




    def step_reference(self, data: mujoco.MjData) -> tuple[float, float]:
        """The straightforward formulation of :meth:`step` (keeps its own previous pose)."""
        caps = human_capsules_reference(self.model, data, self.geoms)
        d_fp = footprint_distance_reference(caps, self.circle)
        ends = caps.endpoints_m
        mat = data.geom_xmat[self.geoms].reshape(len(self.geoms), 9)
        speed = 0.0
        if self._prev_reference is not None:
            step, turn = ends - self._prev_reference[0], mat - self._prev_reference[1]
            sq, k = (step * step).sum(1), len(caps.radius_m)
            end = np.sqrt(np.maximum(sq[:k], sq[k:]))  # the faster end point of each capsule
            rot = sum(turn[:, j] * turn[:, j] for j in range(9))  # left to right, as the kernel
            surface = end + caps.radius_m * np.sqrt(0.5 * rot)  # ‖ΔR‖₂ = ‖ΔR‖_F / √2
            speed = float(surface.max()) / self.dt_s
        self._prev_reference = (ends, mat.copy())
        return d_fp, speed




    def lower_bounds_reference(self, data: mujoco.MjData) -> FloatArray:
        """The straightforward formulation of :meth:`lower_bounds`."""
        diff = data.geom_xpos[self._sel_h][:, None, :] - data.geom_xpos[self._sel_r][None, :, :]
        return np.sqrt((diff * diff).sum(2)) - self._rhr

