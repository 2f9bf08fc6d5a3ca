"""Reading recorded sequences in the EuRoC / ASL folder layout as sensor batches (`executive estimate`).

  DIR/mav0/cam0/data.csv      #timestamp [ns],filename
  DIR/mav0/cam0/data/*.png    the images (any size, 8-bit gray or colour)
  DIR/mav0/cam0/sensor.yaml   T_BS (camera in the body frame), resolution, intrinsics [fu, fv, cu, cv],
                              distortion_model radial-tangential (distortion_coefficients [k1, k2, p1, p2]) or
                              equidistant (fisheye: [k1, k2, k3, k4]); optional timeshift_cam_imu [s] (Kalibr's:
                              t_imu = t_cam + shift)
  DIR/mav0/imu0/data.csv      optional: #timestamp [ns], w_x, w_y, w_z [rad/s], a_x, a_y, a_z [m/s^2]
The body frame of the output is EuRoC's B (the IMU frame); poses are written in TUM format.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
import yaml

from hal.types import CameraCalibration, CameraFrame, ImuSample, LinkHealth, SensorBatch


class DatasetError(ValueError):
    """A dataset that cannot be read (one-line reason naming the file)."""


@dataclass(frozen=True)
class Dataset:
    """Image list, calibration and IMU samples of one sequence."""

    root: Path
    calibration: CameraCalibration
    image_times_s: np.ndarray
    image_paths: tuple[Path, ...]
    imu: tuple[ImuSample, ...]


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from None
    lines = [line for line in text.splitlines() if not line.startswith("%YAML")]
    try:
        data = yaml.safe_load("\n".join(lines))
    except yaml.YAMLError as exc:
        raise DatasetError(f"{path}: invalid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a mapping of keys")
    return data


def _matrix(data: dict, key: str, path: Path) -> np.ndarray:
    node = data.get(key)
    if node is None:
        return np.eye(4)
    values = node.get("data") if isinstance(node, dict) else node
    try:
        return np.array(values, float).reshape(4, 4)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: {key}: expected 16 numbers (4 x 4, row-major)") from None


def calibration_from_yaml(path: Path) -> CameraCalibration:
    """CameraCalibration from an EuRoC cam0/sensor.yaml (pinhole; radial-tangential, none or equidistant)."""
    data = _read_yaml(path)
    for key in ("resolution", "intrinsics"):
        if key not in data:
            raise DatasetError(f"{path}: missing key {key}")
    model = str(data.get("camera_model", "pinhole"))
    if model != "pinhole":
        raise DatasetError(f"{path}: camera_model {model!r} is not supported (pinhole)")
    distortion_model = str(data.get("distortion_model", "radial-tangential"))
    coefficients = [float(v) for v in data.get("distortion_coefficients", [0.0, 0.0, 0.0, 0.0])]
    distortion_model = {"radtan": "radial-tangential", "none": "radial-tangential", "equi": "equidistant",
                        "fisheye": "equidistant"}.get(distortion_model, distortion_model)
    if distortion_model not in ("radial-tangential", "equidistant") or len(coefficients) != 4:
        raise DatasetError(f"{path}: distortion_model must be radial-tangential or equidistant, with 4 coefficients")
    try:
        time_offset_s = -float(data.get("timeshift_cam_imu", 0.0))
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: timeshift_cam_imu must be a number of seconds") from None
    try:
        width, height = (int(v) for v in data["resolution"])
        fx, fy, cx, cy = (float(v) for v in data["intrinsics"])
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: resolution needs [width, height], intrinsics [fu, fv, cu, cv]") from None
    T_BS = _matrix(data, "T_BS", path)
    return CameraCalibration(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy,
                             distortion=tuple(coefficients), R_HC=tuple(tuple(r) for r in T_BS[:3, :3].tolist()),
                             t_H_cam_m=tuple(T_BS[:3, 3].tolist()), distortion_model=distortion_model,
                             time_offset_s=time_offset_s)


def _csv_rows(path: Path) -> list[list[str]]:
    try:
        with path.open(newline="") as handle:
            return [row for row in csv.reader(handle) if row and not row[0].lstrip().startswith("#")]
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from None


def load_dataset(root: str | Path, use_imu: bool = True) -> Dataset:
    """Read a sequence's image list, camera calibration and (optionally) IMU samples."""
    root = Path(root)
    cam_dir = root / "mav0" / "cam0"
    if not (cam_dir / "data.csv").is_file():
        raise DatasetError(f"{cam_dir / 'data.csv'}: not found (expected the EuRoC layout DIR/mav0/cam0/)")
    calibration = calibration_from_yaml(cam_dir / "sensor.yaml")
    times, paths = [], []
    for line, row in enumerate(_csv_rows(cam_dir / "data.csv"), start=1):
        try:
            times.append(int(row[0]) * 1e-9)
            paths.append(cam_dir / "data" / row[1].strip())
        except (IndexError, ValueError):
            raise DatasetError(f"{cam_dir / 'data.csv'}: row {line}: expected timestamp_ns,filename") from None
    order = np.argsort(times)
    imu: list[ImuSample] = []
    imu_csv = root / "mav0" / "imu0" / "data.csv"
    if use_imu and imu_csv.is_file():
        R_BI = _matrix(_read_yaml(imu_csv.parent / "sensor.yaml"), "T_BS", imu_csv.parent / "sensor.yaml")[:3, :3] \
            if (imu_csv.parent / "sensor.yaml").is_file() else np.eye(3)
        for line, row in enumerate(_csv_rows(imu_csv), start=1):
            try:
                values = [float(v) for v in row[:7]]
            except ValueError:
                raise DatasetError(f"{imu_csv}: row {line}: expected 7 numbers") from None
            if len(values) < 7:
                raise DatasetError(f"{imu_csv}: row {line}: expected 7 numbers")
            gyro = R_BI @ np.array(values[1:4])
            accel = R_BI @ np.array(values[4:7])
            imu.append(ImuSample(values[0] * 1e-9, tuple(accel.tolist()), tuple(gyro.tolist())))
        imu.sort(key=lambda s: s.t_s)
    return Dataset(root, calibration, np.array(times)[order], tuple(paths[i] for i in order), tuple(imu))


def batches(dataset: Dataset) -> Iterator[SensorBatch]:
    """One SensorBatch per image, carrying the IMU samples up to its timestamp."""
    k = 0
    cal = dataset.calibration
    for seq, (t, path) in enumerate(zip(dataset.image_times_s, dataset.image_paths)):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DatasetError(f"{path}: missing or unreadable image")
        if image.shape != (cal.height, cal.width):
            raise DatasetError(f"{path}: image is {image.shape[1]}x{image.shape[0]}, sensor.yaml says "
                               f"{cal.width}x{cal.height}")
        start = k
        while k < len(dataset.imu) and dataset.imu[k].t_s <= t + 1e-9:
            k += 1
        frame = CameraFrame(float(t), seq, cal.width, cal.height, image=image)
        yield SensorBatch(t_s=float(t), imu=dataset.imu[start:k], frames=(frame,), attitude=None, battery_v=None,
                          link=LinkHealth(connected=True, last_rx_s=float(t)), armed=False)
