"""Pixel <-> metre maps of the rig's two cameras, fitted from the ROI's corner marks.

Each camera is modelled as orthographic (a telecentric view of a thin workspace): an affine map
``world = M @ [u, v, 1]`` from pixel coordinates (u = column, v = row; a pixel's centre is at integer
coordinates, as in OpenCV's image moments) to the two world axes the camera sees, in metres:
the top camera sees (x, y), the side camera (x, z). The map is fitted by least squares to the corner
marks' pixel centroids and their known positions; residuals are kept so a bad fit can be refused.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

VIEW_AXES = {"top": (0, 1), "side": (0, 2)}  # world axes (x=0, y=1, z=2) each camera sees


@dataclass
class CameraCalibration:
    """Affine pixel -> metre map of one camera. ``matrix`` (2, 3): world_ab = matrix @ [u, v, 1] (m)."""

    matrix: np.ndarray
    axes: tuple[int, int] = (0, 1)
    residual_px: float = 0.0  # RMS fit residual of the marks, px

    def __post_init__(self) -> None:
        self.matrix = np.asarray(self.matrix, dtype=np.float64)
        if self.matrix.shape != (2, 3) or not np.isfinite(self.matrix).all():
            raise ValueError(f"camera calibration matrix must be a finite 2x3 array, got {self.matrix!r}")
        if abs(np.linalg.det(self.matrix[:, :2])) < 1e-18:
            raise ValueError("camera calibration matrix is singular (pixels do not span the view)")
        self.axes = tuple(int(a) for a in self.axes)
        if len(self.axes) != 2 or not all(0 <= a <= 2 for a in self.axes) or self.axes[0] == self.axes[1]:
            raise ValueError(f"camera axes must be two distinct world axes in 0..2, got {self.axes}")

    @classmethod
    def ideal(cls, view: str, image_size: int = 800, fov: float = 0.025,
              centre: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> CameraCalibration:
        """A square camera centred on ``centre`` (m) seeing ``fov`` (m) over ``image_size`` px; image up = +y / +z."""
        if view not in VIEW_AXES:
            raise ValueError(f"view must be one of {list(VIEW_AXES)}, got {view!r}")
        if image_size < 2 or not fov > 0:
            raise ValueError(f"image_size (px) must be >= 2 and fov (m) > 0, got {image_size}, {fov}")
        s = fov / image_size
        c = (image_size - 1) / 2
        a, b = VIEW_AXES[view]
        m = [[s, 0.0, centre[a] - s * c], [0.0, -s, centre[b] + s * c]]
        return cls(np.array(m), VIEW_AXES[view])

    @classmethod
    def fit(cls, pixels: np.ndarray, world: np.ndarray, axes: tuple[int, int]) -> CameraCalibration:
        """Least-squares affine map from >= 3 marks: ``pixels`` (N, 2) px -> ``world`` (N, 2) m on ``axes``."""
        px, w = np.asarray(pixels, np.float64), np.asarray(world, np.float64)
        if px.ndim != 2 or px.shape[1] != 2 or w.shape != px.shape or len(px) < 3:
            raise ValueError(f"fit needs >= 3 matching (u, v) / world pairs, got shapes {px.shape} and {w.shape}")
        a = np.hstack([px, np.ones((len(px), 1))])
        sol, *_ = np.linalg.lstsq(a, w, rcond=None)
        cal = cls(sol.T, axes)
        back = cal.to_pixel(w)
        cal.residual_px = float(np.sqrt(((back - px) ** 2).sum(1).mean()))
        return cal

    @property
    def metres_per_pixel(self) -> float:
        """Geometric mean scale (m/px)."""
        return float(np.sqrt(abs(np.linalg.det(self.matrix[:, :2]))))

    def to_world(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> metres (..., 2) on this camera's two axes."""
        uv = np.asarray(uv, np.float64)
        return uv @ self.matrix[:, :2].T + self.matrix[:, 2]

    def to_pixel(self, ab: np.ndarray) -> np.ndarray:
        """Metres (..., 2) on this camera's axes -> pixels (..., 2)."""
        ab = np.asarray(ab, np.float64)
        return (ab - self.matrix[:, 2]) @ np.linalg.inv(self.matrix[:, :2]).T

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """World points (..., 3) m -> pixels (..., 2) (orthographic along the unseen axis)."""
        xyz = np.asarray(xyz, np.float64)
        return self.to_pixel(xyz[..., list(self.axes)])

    def to_dict(self) -> dict:
        return {"matrix": self.matrix.tolist(), "axes": list(self.axes), "residual_px": self.residual_px}

    @classmethod
    def from_dict(cls, d: dict) -> CameraCalibration:
        try:
            return cls(np.array(d["matrix"]), tuple(d["axes"]), float(d.get("residual_px", 0.0)))
        except KeyError as e:
            raise ValueError(f"camera calibration is missing {e}") from None


@dataclass
class RigCalibration:
    """Both cameras' maps; ``views`` maps "top" and "side" to a ``CameraCalibration``."""

    views: dict[str, CameraCalibration] = field(default_factory=dict)
    image_size: tuple[int, int] = (800, 800)  # (width, height) px

    def __post_init__(self) -> None:
        missing = [v for v in VIEW_AXES if v not in self.views]
        if missing:
            raise ValueError(f"rig calibration needs views {list(VIEW_AXES)}; missing {missing}")
        for v, cal in self.views.items():
            if cal.axes != VIEW_AXES.get(v, cal.axes):
                raise ValueError(f"view {v!r} must see world axes {VIEW_AXES[v]}, calibration has {cal.axes}")

    @classmethod
    def ideal(cls, image_size: int = 800, fov: float = 0.025) -> RigCalibration:
        return cls({v: CameraCalibration.ideal(v, image_size, fov) for v in VIEW_AXES}, (image_size, image_size))

    @property
    def top(self) -> CameraCalibration:
        return self.views["top"]

    @property
    def side(self) -> CameraCalibration:
        return self.views["side"]

    def to_dict(self) -> dict:
        return {"image_size": list(self.image_size), "views": {k: v.to_dict() for k, v in self.views.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> RigCalibration:
        if not isinstance(d, dict) or "views" not in d:
            raise ValueError("rig calibration file must hold a mapping with 'views'")
        return cls({k: CameraCalibration.from_dict(v) for k, v in d["views"].items()},
                   tuple(d.get("image_size", (800, 800))))

    def save(self, path: str | Path) -> Path:
        """Write JSON, or YAML for a ``.yaml``/``.yml`` path."""
        path = Path(path)
        if path.suffix in (".yaml", ".yml"):
            path.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
        else:
            path.write_text(json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path) -> RigCalibration:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"rig calibration file {path} does not exist "
                                    "(make one with `microbot rig calibrate`)")
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            return cls.from_dict(yaml.safe_load(text))
        return cls.from_dict(json.loads(text))


def roi_corner_marks(view: str, roi_size=(0.020, 0.020, 0.010), roi_centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World positions (4, 2) m of the ROI's corner marks seen by ``view``, ordered TL, TR, BR, BL in the image.

    TL = (low a, high b) etc., for the ideal orientation (image up = +b)."""
    a, b = VIEW_AXES[view]
    lo = [roi_centre[i] - roi_size[i] / 2 for i in (a, b)]
    hi = [roi_centre[i] + roi_size[i] / 2 for i in (a, b)]
    return np.array([[lo[0], hi[1]], [hi[0], hi[1]], [hi[0], lo[1]], [lo[0], lo[1]]])


def find_marks(image: np.ndarray, min_area: float = 4.0, max_area: float = 60.0,
               threshold: float | None = None, contrast: float = 0.7, background_px: int = 41) -> np.ndarray:
    """Pixel centroids (N, 2) of small dark dots (area in px^2 within [min_area, max_area]).

    A pixel is dark where it is below ``contrast`` times the local background (a ``background_px`` median, wider
    than the MR, so uneven light and vignetting do not hide the marks in the image corners), or below
    ``threshold`` (a grey level) where one is given."""
    import cv2

    img = _gray(image)
    if threshold is None:
        bg = cv2.medianBlur(img, int(background_px) | 1).astype(np.float32)
        mask = (img.astype(np.float32) < contrast * bg).astype(np.uint8)
    else:
        mask = (img < threshold).astype(np.uint8)
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = [i for i in range(1, n) if min_area <= stats[i, cv2.CC_STAT_AREA] <= max_area]
    out = []
    for i in keep:  # sub-pixel: darkness-weighted centroid in a window around the component
        x, y, w, h = stats[i, :4]
        x0, y0 = max(0, x - 3), max(0, y - 3)
        win = img[y0:y + h + 3, x0:x + w + 3].astype(np.float64)
        bg = np.median(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]]))
        wgt = np.clip(bg - win, 0, None)
        m = cv2.moments(wgt)
        out.append((x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]) if m["m00"] > 0 else tuple(cents[i]))
    return np.array(out, dtype=np.float64).reshape(-1, 2)


def order_corners(points: np.ndarray) -> np.ndarray:
    """Four image points -> ordered TL, TR, BR, BL (by angle around their mean, image v pointing down)."""
    p = np.asarray(points, np.float64)
    if p.shape != (4, 2):
        raise ValueError(f"expected 4 corner marks, found {len(p)}")
    c = p.mean(0)
    ang = np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0])  # image coords: TL has angle about -3/4 pi
    order = np.argsort(ang)  # -pi..pi: TL, TR, BR, BL
    return p[order]


def calibrate_view(image: np.ndarray, view: str, roi_size=(0.020, 0.020, 0.010), roi_centre=(0.0, 0.0, 0.0),
                   max_residual_px: float = 1.0, **mark_kw) -> CameraCalibration:
    """Fit one camera's map from the ROI's four corner marks in ``image``; refuses a poor fit."""
    if view not in VIEW_AXES:
        raise ValueError(f"view must be one of {list(VIEW_AXES)}, got {view!r}")
    marks = find_marks(image, **mark_kw)
    if len(marks) != 4:
        raise ValueError(f"{view} camera: found {len(marks)} corner marks, need exactly 4 (check light and focus)")
    cal = CameraCalibration.fit(order_corners(marks), roi_corner_marks(view, roi_size, roi_centre), VIEW_AXES[view])
    if cal.residual_px > max_residual_px:
        raise ValueError(f"{view} camera: corner marks fit with {cal.residual_px:.2f} px RMS residual "
                         f"(> {max_residual_px} px); the marks are not where the ROI says")
    return cal


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3 and img.shape[2] == 3:
        img = (img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).astype(np.uint8)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 grayscale (H, W) or RGB image, got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img)
