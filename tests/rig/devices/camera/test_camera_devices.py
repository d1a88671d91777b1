import cv2
import numpy as np
import pytest

from rig.core.camera import Intrinsics
from rig.core.geometry import look_at
from rig.devices.camera.opencv_camera import OpenCVCamera
from rig.devices.camera.render import render
from rig.devices.camera.scene import make_lettuce_scene
from rig.devices.camera.sim_camera import SimCamera
from rig.core.errors import DeviceError

INTR = Intrinsics(np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), np.zeros(5), 320, 240)


@pytest.fixture(scope="module")
def scene():
    return make_lettuce_scene([0.5, 0.5, 0.0], np.random.default_rng(0), tray_texture_px=256)


def test_sim_camera_renders_true_pose_with_mount_offset(scene):
    pose = look_at([0.5, 0.3, 0.4], [0.5, 0.5, 0.0])
    offset = np.eye(4)
    offset[:3, 3] = [0.01, 0.0, 0.0]
    cam = SimCamera(scene, INTR, lambda: pose, np.random.default_rng(1), noise_sigma=0.0, sim_mount_offset=offset)
    with pytest.raises(DeviceError, match="not open"):
        cam.capture()
    with cam:
        frame = cam.capture()
    np.testing.assert_allclose(cam.last_world_T_cam, pose @ offset)
    np.testing.assert_array_equal(frame, render(scene, INTR, pose @ offset))
    assert not np.array_equal(frame, render(scene, INTR, pose))
    assert cam.frames_captured == 1 and not cam.is_open


def test_sim_camera_fail_hook_raises_then_recovers(scene):
    cam = SimCamera(scene, INTR, lambda: look_at([0.5, 0.3, 0.4], [0.5, 0.5, 0.0]), np.random.default_rng(1))
    cam.open()
    cam.sim_fail_next(2)
    for _ in range(2):
        with pytest.raises(DeviceError, match="simulated frame read failure"):
            cam.capture()
    assert cam.capture().shape == (240, 320, 3)
    bad = SimCamera(scene, INTR, lambda: np.eye(3), np.random.default_rng(1))
    bad.open()
    with pytest.raises(DeviceError, match="pose source"):
        bad.capture()


def _write_video(path, n_frames=10, size=(160, 120)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    assert writer.isOpened()
    for i in range(n_frames):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[:, :, 1] = 20 * i
        cv2.putText(frame, str(i), (40, 80), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
        writer.write(frame)
    writer.release()


def test_opencv_camera_reads_video_file(tmp_path):
    video = tmp_path / "clip.avi"
    _write_video(video)
    cam = OpenCVCamera(str(video), 160, 120, warmup_frames=2)
    cam.open()
    assert set(cam.settings_accepted) >= {"frame_width", "frame_height", "autofocus"}
    frame = cam.capture()  # frame 3 (0 read on open, 1-2 warm-up)
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert abs(float(frame[5:20, 5:20, 1].mean()) - 60) < 6  # MJPG is lossy
    for _ in range(6):
        cam.capture()
    with pytest.raises(DeviceError, match="frame read failed during capture"):
        cam.capture()  # end of file
    cam.close()
    with pytest.raises(DeviceError, match="not open"):
        cam.capture()


def test_opencv_camera_errors_name_the_device(tmp_path):
    missing = tmp_path / "nope.avi"
    with pytest.raises(DeviceError, match="nope.avi.*cannot open"):
        OpenCVCamera(str(missing), 160, 120).open()
    video = tmp_path / "clip.avi"
    _write_video(video)
    with pytest.raises(DeviceError, match=r"clip.avi.*640x480 not honoured, device delivers 160x120"):
        OpenCVCamera(str(video), 640, 480).open()
    with pytest.raises(DeviceError, match="during warm-up"):
        OpenCVCamera(str(video), 160, 120, warmup_frames=20).open()


def test_opencv_camera_empty_frame_is_device_error():
    class EmptyReads:
        def isOpened(self):
            return True

        def set(self, prop, value):
            return prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT)

        def read(self):
            return True, np.zeros((0, 0, 3), np.uint8)

        def release(self):
            pass

    cam = OpenCVCamera(7, 640, 480, capture_factory=lambda device: EmptyReads())
    with pytest.raises(DeviceError, match="camera 7: frame read failed during opening"):
        cam.open()
    assert cam.settings_accepted["frame_width"] and not cam.settings_accepted["autofocus"]
    assert not cam.is_open


@pytest.mark.parametrize("frame", [np.zeros((480, 640, 3), np.int32), np.zeros((480, 640, 4), np.uint8)],
                         ids=["int32", "bgra"])
def test_opencv_camera_refuses_a_frame_that_is_not_uint8_bgr(frame):
    """A raw pixel format passed the size check and was written into the stack (a grey frame is
    converted to BGR when read)."""
    class Reads:
        def isOpened(self):
            return True

        def set(self, prop, value):
            return True

        def read(self):
            return True, frame.copy()

        def release(self):
            pass

    cam = OpenCVCamera(7, 640, 480, warmup_frames=0, capture_factory=lambda device: Reads())
    cam.open()
    with pytest.raises(DeviceError, match=rf"camera 7: frame is {frame.dtype} with shape \({frame.shape[0]}, "
                                          r".*expected uint8 BGR \(480, 640, 3\): check the camera's pixel format"):
        cam.capture()
