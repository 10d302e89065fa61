"""The fixed third-person camera: pose, per-episode jitter, intrinsics and extrinsics.

World frame, metres, degrees for angles. The default pose is a right-shoulder viewpoint in front of
and to the right of the robot, looking down at the table so that the whole arm and the table are in
view. It is the same for every arm (arms are placed so their bases coincide).

One view cannot tell how far along its own ray a point is: moved 40 mm along the ray, the tool's
picture barely changes (3 % of scale at 1.15 m), across it the tool moves 5 px. `twin_azimuth` adds a
second view of the same camera from another heading, stacked below the first in the same frame, so
that a displacement along one view's ray moves the tool across the other's.

Nor does a view of the whole workspace see the gripper: closing the fingers on a cube changes a
128-px frame by under 3 % of a 4-cm move of the arm (README, `djepa eval views`). `wrist` adds the
arm's own eye-in-hand camera (robosuite's `robot0_eye_in_hand` on the hand, with the robot model's
field of view) as a second view below the first, where the fingers and the object between them
fill the picture.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

MIN_SIZE, MAX_SIZE = 16, 2048
WRIST_CAMERA = "robot0_eye_in_hand"  # robosuite's camera on every arm's hand (`CameraSpec.wrist`)


@dataclass(frozen=True)
class CameraSpec:
    """A look-at camera.

    Attributes:
        lookat: point the optical axis passes through, world frame (m).
        distance: camera-to-lookat distance (m).
        azimuth: heading of the camera around the world z axis, deg (0 = camera on +x looking -x).
        elevation: angle below the horizon, deg (positive looks down).
        fovy: vertical field of view, deg.
        width, height: image size in pixels.
        twin_azimuth: None (one view), or the heading of a second view (deg): the same look-at,
            distance and elevation from this azimuth. The frame is then the two views stacked, this
            camera's on top, each `width x height/2` px with half the vertical field of view
            (`fovy/2`), so the frame keeps its size and about its pixels per degree (`views()`).
        wrist: True adds the arm's eye-in-hand camera (`WRIST_CAMERA`) as a second view below this
            one, stacked the same way (two views of `width x height/2`; this one with `fovy/2`). It
            moves with the hand, so it has no fixed pose: `views()` lists the fixed views only.
    """

    lookat: tuple[float, float, float] = (-0.2, 0.0, 1.02)
    distance: float = 1.75
    azimuth: float = -45.0
    elevation: float = 25.0
    fovy: float = 45.0
    width: int = 128
    height: int = 128
    twin_azimuth: float | None = None
    wrist: bool = False

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and MIN_SIZE <= v <= MAX_SIZE):
                raise ValueError(f"camera {name} must be an integer in [{MIN_SIZE}, {MAX_SIZE}], got {v!r}")
        if not 1.0 <= self.fovy <= 170.0:
            raise ValueError(f"camera fovy must be in [1, 170] degrees, got {self.fovy}")
        if self.distance <= 0:
            raise ValueError(f"camera distance must be positive, got {self.distance}")
        if self.twin_azimuth is not None and self.wrist:
            raise ValueError("a camera has a twin view or a wrist view, not both")
        if (self.twin_azimuth is not None or self.wrist) and (self.height % 2 or self.height < 2 * MIN_SIZE):
            raise ValueError(f"a {'twin' if self.twin_azimuth is not None else 'wrist'} camera stacks two views "
                             f"of height/2: height must be even and >= {2 * MIN_SIZE}, got {self.height}")

    def views(self) -> tuple["CameraSpec", ...]:
        """The fixed single views the frame is made of, top to bottom: `(self,)`, or with `twin_azimuth`
        this camera and its twin, each `width x height/2` px with field of view `fovy/2`; with `wrist`
        this camera's half alone (the wrist view below it moves with the hand: `n_views`)."""
        if self.twin_azimuth is None and not self.wrist:
            return (self,)
        half = replace(self, height=self.height // 2, fovy=self.fovy / 2, twin_azimuth=None, wrist=False)
        return (half,) if self.wrist else (half, replace(half, azimuth=self.twin_azimuth))

    @property
    def n_views(self) -> int:
        """Views stacked in a frame: the fixed ones and the wrist view."""
        return len(self.views()) + int(self.wrist)

    def as_dict(self) -> dict:
        """The fields, JSON-ready (`twin_azimuth` and `wrist` only when set: a one-view camera reads as
        before)."""
        d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}
        if d["twin_azimuth"] is None:
            del d["twin_azimuth"]
        if not d["wrist"]:
            del d["wrist"]
        return d

    def resized(self, width: int, height: int | None = None) -> "CameraSpec":
        return replace(self, width=width, height=height if height is not None else width)

    def jittered(self, rng: np.random.Generator, scale: float) -> "CameraSpec":
        """A perturbed copy mimicking an uncalibrated camera.

        `scale` = 1 gives about ±3 cm of look-at, ±5 cm of distance and ±3° of azimuth/elevation
        (uniform); 0 returns the camera unchanged.
        """
        if scale <= 0:
            return self
        u = rng.uniform(-1.0, 1.0, size=6) * scale
        return replace(
            self,
            lookat=tuple(float(v) for v in np.asarray(self.lookat) + 0.03 * u[:3]),
            distance=float(self.distance + 0.05 * u[3]),
            azimuth=float(self.azimuth + 3.0 * u[4]),
            twin_azimuth=None if self.twin_azimuth is None else float(self.twin_azimuth + 3.0 * u[4]),
            elevation=float(self.elevation + 3.0 * u[5]),
        )

    def position(self) -> np.ndarray:
        """Camera centre in the world frame (m)."""
        az, el = np.deg2rad(self.azimuth), np.deg2rad(self.elevation)
        offset = self.distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return np.asarray(self.lookat, dtype=np.float64) + offset

    def ray(self) -> np.ndarray:
        """Unit vector from the look-at toward the (first view's) camera centre, world frame: the
        direction a single view sees least (a point moved along it stays on the same pixel)."""
        r = self.position() - np.asarray(self.lookat, dtype=np.float64)
        return r / np.linalg.norm(r)

    def rotation(self) -> np.ndarray:
        """World-from-camera rotation (3x3), MuJoCo convention: camera looks along -z, +y is up."""
        forward = np.asarray(self.lookat) - self.position()
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return np.stack([right, up, -forward], axis=1)

    def quat_wxyz(self) -> np.ndarray:
        """World-from-camera orientation as a unit quaternion (w, x, y, z)."""
        import mujoco

        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, self.rotation().reshape(-1))
        return q

    def intrinsics(self) -> np.ndarray:
        """Pinhole intrinsics K (3x3) in pixels, OpenCV convention (x right, y down)."""
        f = 0.5 * self.height / np.tan(np.deg2rad(self.fovy) / 2)
        return np.array([[f, 0.0, self.width / 2], [0.0, f, self.height / 2], [0.0, 0.0, 1.0]])

    def extrinsics(self) -> np.ndarray:
        """World-from-camera homogeneous transform (4x4), MuJoCo camera axes."""
        T = np.eye(4)
        T[:3, :3] = self.rotation()
        T[:3, 3] = self.position()
        return T

    def to_attrs(self) -> dict:
        """JSON-serialisable description for store attributes (a twin camera: the first view's
        intrinsics and extrinsics, and each view's under `views`, top to bottom)."""
        first = self.views()[0]
        attrs = {
            **self.as_dict(),
            "intrinsics": first.intrinsics().tolist(),
            "extrinsics_world_from_camera": first.extrinsics().tolist(),
            "convention": "MuJoCo camera axes (looks along -z, +y up); intrinsics in OpenCV pixels",
        }
        if self.twin_azimuth is not None:
            attrs["views"] = [v.to_attrs() for v in self.views()]
        if self.wrist:
            attrs["wrist_camera"] = WRIST_CAMERA
        return attrs

    @classmethod
    def from_attrs(cls, attrs: dict) -> "CameraSpec":
        fields = {k: attrs[k] for k in ("lookat", "distance", "azimuth", "elevation", "fovy", "width", "height")}
        fields["lookat"] = tuple(fields["lookat"])
        return cls(**fields, twin_azimuth=attrs.get("twin_azimuth"), wrist=bool(attrs.get("wrist", False)))
