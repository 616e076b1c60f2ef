"""Per-call masks of TrackBase.feed (VioManager.feed_measurement_camera's ``masks``)."""
import cv2
import numpy as np
import pytest

from openvins_py.cam import make_camera
from openvins_py.track import TrackerOptions, TrackKLT


def _texture(h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)), (0, 0), 2.0)
    return ((img - img.min()) / (img.max() - img.min()) * 255).astype(np.uint8)


def _tracker(num_pts=80, **kw):
    cam = make_camera("radtan", [300.0, 300.0, 160, 120], [0, 0, 0, 0], [320, 240])
    return TrackKLT({0: cam, 1: cam}, TrackerOptions(num_pts=num_pts, grid_x=4, grid_y=3,
                                                     fast_threshold=10, **kw))


def test_frame_mask_keeps_features_out_and_applies_to_that_call_only():
    img = _texture()
    mask = np.zeros_like(img)
    mask[:, :160] = 255                          # no features in the left half
    tr = _tracker(num_pts=400)                   # more than half the image can hold
    tr.feed(0.0, {0: img}, masks={0: mask})
    ids, uv, uvn = tr.last_observations()[0]
    assert ids.shape[0] > 20 and uv[:, 0].min() >= 160 - 1
    tr.feed(0.05, {0: img})                      # the next call has no mask: left half filled
    _, uv2, _ = tr.last_observations()[0]
    assert (uv2[:, 0] < 150).sum() > 10


def test_frame_mask_adds_to_the_configured_mask():
    img = _texture(seed=1)
    fixed = np.zeros_like(img)
    fixed[:120, :] = 255                         # config: no features in the top half
    frame = np.zeros_like(img)
    frame[:, 160:] = 255                         # this frame: none in the right half either
    tr = _tracker(use_mask=True, masks={0: fixed})
    tr.feed(0.0, {0: img}, masks={0: frame})
    _, uv, _ = tr.last_observations()[0]
    assert uv.shape[0] > 5
    assert uv[:, 1].min() >= 120 - 1 and uv[:, 0].max() <= 160
    with pytest.raises(ValueError, match="mask for camera 1 without its image"):
        tr.feed(0.05, {0: img}, masks={1: frame})
    with pytest.raises(ValueError, match="mask of camera 0 is 10x10"):
        tr.feed(0.1, {0: img}, masks={0: np.zeros((10, 10), np.uint8)})
