"""`executive run ... --dataset DIR`: record camera, IMU and ground truth in the EuRoC / ASL folder layout.

mav0/cam0/data/<t_ns>.png (stamped mid-exposure) + data.csv + sensor.yaml (pinhole, the lens's distortion model,
the camera-IMU timeshift, OpenCV pixel convention, T_BS = camera in the body frame), mav0/imu0/data.csv + sensor.yaml (gyro then
specific force in the body frame H), mav0/state_groundtruth_estimate0/data.csv (body in I,
quaternion w x y z) when the backend has ground truth. Any VIO/SLAM system reading EuRoC can use it.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from executive.records import StepRecord
from hal.types import CameraCalibration


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


class EurocWriter:
    """Observer that writes each step's frames and IMU samples, and ground truth at every IMU sample."""

    def __init__(self, root: Path, calibration: CameraCalibration | None, camera_rate_hz: float,
                 imu_rate_hz: float, truth=None) -> None:
        self.root = Path(root) / "mav0"
        self.cam_dir = self.root / "cam0" / "data"
        self.cam_dir.mkdir(parents=True, exist_ok=True)
        (self.root / "imu0").mkdir(parents=True, exist_ok=True)
        self._cam_csv = open(self.root / "cam0" / "data.csv", "w")
        self._cam_csv.write("#timestamp [ns],filename\n")
        self._imu_csv = open(self.root / "imu0" / "data.csv", "w")
        self._imu_csv.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                            "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n")
        self._truth = truth
        self._gt_csv = None
        if truth is not None:
            (self.root / "state_groundtruth_estimate0").mkdir(parents=True, exist_ok=True)
            self._gt_csv = open(self.root / "state_groundtruth_estimate0" / "data.csv", "w")
            self._gt_csv.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
                               "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1]\n")
        if calibration is not None:
            self._write_camera_yaml(calibration, camera_rate_hz)
        self._write_imu_yaml(imu_rate_hz)

    def _write_camera_yaml(self, c: CameraCalibration, rate_hz: float) -> None:
        T_BS = np.eye(4)
        T_BS[:3, :3] = np.array(c.R_HC)
        T_BS[:3, 3] = c.t_H_cam_m
        doc = {"sensor_type": "camera", "comment": "simulated downward camera (mav-executive sim backend)",
               "T_BS": {"cols": 4, "rows": 4, "data": [float(v) for v in T_BS.ravel()]},
               "rate_hz": float(rate_hz), "resolution": [c.width, c.height], "camera_model": "pinhole",
               "intrinsics": [c.fx, c.fy, c.cx, c.cy], "distortion_model": c.distortion_model,
               "distortion_coefficients": [float(v) for v in c.distortion],
               "timeshift_cam_imu": -float(c.time_offset_s)}
        (self.root / "cam0" / "sensor.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))

    def _write_imu_yaml(self, rate_hz: float) -> None:
        doc = {"sensor_type": "imu", "comment": "body frame H: x forward, y right, z down",
               "T_BS": {"cols": 4, "rows": 4, "data": [float(v) for v in np.eye(4).ravel()]},
               "rate_hz": float(rate_hz)}
        (self.root / "imu0" / "sensor.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))

    def __call__(self, record: StepRecord) -> None:
        for frame in record.batch.frames:
            t_image = frame.t_capture_s - 0.5 * frame.exposure_s  # stamped mid-exposure, as drivers that know it do
            name = f"{_ns(t_image)}.png"
            cv2.imwrite(str(self.cam_dir / name), frame.image)
            self._cam_csv.write(f"{_ns(t_image)},{name}\n")
        for s in record.batch.imu:
            values = ",".join(repr(float(v)) for v in (*s.gyro_H, *s.accel_H))
            self._imu_csv.write(f"{_ns(s.t_s)},{values}\n")
            if self._gt_csv is not None:
                t = self._truth.at(s.t_s)
                q = Rotation.from_euler("ZYX", t.euler_rad[::-1]).as_quat().tolist()  # x y z w
                r, v = t.r_I.tolist(), t.v_I.tolist()
                self._gt_csv.write(f"{_ns(s.t_s)},{r[0]!r},{r[1]!r},{r[2]!r},{q[3]!r},{q[0]!r},{q[1]!r},{q[2]!r},"
                                   f"{v[0]!r},{v[1]!r},{v[2]!r}\n")

    def close(self) -> None:
        for f in (self._cam_csv, self._imu_csv, self._gt_csv):
            if f is not None:
                f.close()
