"""Photo -> network inputs on the astronaut: face, alignment, auto mask, maps, bad inputs.

The automatic mask comes from the shipped segmenter (``weights/hairseg.pt``): the tests that
need it skip without it (and fail under HDHAIR_REQUIRE_EXTRAS=1, as CI runs)."""
import os

import cv2
import numpy as np
import pytest
import skimage.data

from pipeline.data.bust import bust_depth_map
from pipeline.photo.debug_sheet import debug_sheet
from pipeline.photo.face import NoFaceError, bust_eye_pixels, detect_faces
from pipeline.photo.orientation import encode_orientation
from pipeline.photo.preprocess import (
    FaceNotFoundError,
    ImageError,
    ImageSizeError,
    MaskError,
    PreprocessError,
    _warp,
    preprocess,
)


@pytest.fixture(scope="module")
def photo():
    return skimage.data.astronaut()


@pytest.fixture(scope="module")
def inputs(photo):
    from extras import missing

    from pipeline.paths import HAIRSEG_WEIGHTS

    if not HAIRSEG_WEIGHTS.is_file():
        missing(f"the shipped hair segmenter {HAIRSEG_WEIGHTS} is not there")
    return preprocess(photo, fine_size=512)


def test_face_found_and_eyes_on_bust_eyes(photo, inputs):
    faces = detect_faces(photo)
    assert faces and inputs.face is not None
    f = inputs.face
    assert 150 < f.x + f.w / 2 < 300 and 80 < f.y + f.h / 2 < 160  # her face in the 512 photo
    eyes = f.eye_points()
    frame_eyes = inputs.to_frame(eyes)
    np.testing.assert_allclose(frame_eyes, bust_eye_pixels(256), atol=1.0)
    # independent check: mark the detected eye pixels in the photo and find them after warping
    marked = np.zeros(photo.shape[:2], np.float32)
    for ex, ey in eyes:
        marked[int(ey) - 1:int(ey) + 2, int(ex) - 1:int(ex) + 2] = 1.0
    warped = _warp(marked, inputs.transform, 256)
    for (bx, by) in bust_eye_pixels(256):
        y0, x0 = int(by) - 4, int(bx) - 4
        win = warped[y0:y0 + 9, x0:x0 + 9]
        yy, xx = np.mgrid[y0:y0 + 9, x0:x0 + 9] + 0.5
        c = np.array([(xx * win).sum(), (yy * win).sum()]) / win.sum()
        assert np.hypot(c[0] - bx, c[1] - by) < 2.0


def test_auto_mask_covers_hair(photo, inputs):
    """The segmenter's mask on the astronaut: her hair above the face, not her face, not
    the photo's corners; the aligned mask is the warped photo mask."""
    f = inputs.face
    m = inputs.mask_photo
    assert inputs.mask_source == "segmenter"
    assert m.shape == photo.shape[:2] and m.dtype == bool
    eyes = f.eye_points()
    iod = f.interocular
    top = m[int(eyes[:, 1].mean() - 1.6 * iod):int(eyes[:, 1].mean() - 1.0 * iod), int(eyes[0, 0]):int(eyes[1, 0])]
    assert top.mean() > 0.9
    cx, cy = int(f.nose[0]), int(f.nose[1])
    assert not m[cy - 8:cy + 8, cx - 8:cx + 8].any()  # nose
    for r, c in [(0, 0), (0, -1), (-1, 0), (-1, -1)]:
        assert not m[r, c]
    assert 0.01 < m.mean() < 0.1  # a head of short hair, not the whole photo
    np.testing.assert_array_equal(inputs.mask_256, _warp(m.astype(np.float32), inputs.transform, 256) > 0.5)


def test_fields(inputs, photo):
    r = inputs
    assert r.image_256.shape == (256, 256, 3) and r.image_256.dtype == np.uint8
    assert r.image_fine.shape == (512, 512, 3) and r.mask_fine.shape == (512, 512)
    assert r.mask_256.dtype == bool and r.mask_256.any()
    assert r.theta_256.dtype == np.float32 and r.theta_256.min() >= 0 and r.theta_256.max() < np.pi
    assert np.all(r.confidence_256[~r.mask_256] == 0)
    np.testing.assert_allclose(r.orientation_256, encode_orientation(r.theta_256, r.mask_256))
    lum = r.luminance_fine
    assert lum.shape == (512, 512) and lum.dtype == np.float32
    assert np.all(lum[~r.mask_fine] == 0) and 0 <= lum.min() and lum.max() <= 1
    # luminance reference: plain-numpy sRGB -> CIE L*, stretched over the 1..99th percentiles
    c = r.image_fine.astype(np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    Y = lin @ np.array([0.2126, 0.7152, 0.0722])
    L = np.where(Y > 0.008856, 116 * np.cbrt(Y) - 16, 903.3 * Y) / 100
    lo, hi = np.percentile(L[r.mask_fine], [1, 99])
    ref = np.where(r.mask_fine, np.clip((L - lo) / (hi - lo), 0, 1), 0)
    assert np.abs(ref - lum).mean() < 0.01
    d, bm = bust_depth_map(256)
    np.testing.assert_array_equal(r.bust_depth_256, d)
    np.testing.assert_array_equal(r.bust_mask_256, bm)
    assert r.photo.shape == photo.shape
    xy = np.array([[10.0, 20.0], [300.5, 100.25]])
    np.testing.assert_allclose(r.to_photo(r.to_frame(xy)), xy, atol=1e-9)
    # the photo pixel under a frame pixel centre has the frame pixel's colour
    q = np.array([128.5, 90.5])
    px, py = r.to_photo(q)
    assert np.abs(r.image_256[90, 128].astype(int) - photo[int(py), int(px)].astype(int)).max() < 40


def test_orientation_is_filtered_at_512_whatever_the_fine_size(photo, inputs):
    """theta_256 is the 512 px warp's Gabor map pooled to 256 (pooled_orientation_map),
    the same for every fine_size, and equals that function on the 512 px inputs."""
    from pipeline.photo.orientation import pooled_orientation_map

    t_ref, c_ref = pooled_orientation_map(inputs.image_fine, inputs.mask_256, inputs.mask_fine)
    np.testing.assert_array_equal(inputs.theta_256, t_ref)
    np.testing.assert_array_equal(inputs.confidence_256, c_ref)
    for size in (256, 1024):
        r = preprocess(photo, fine_size=size)
        assert r.image_fine.shape[0] == size
        d = np.abs(np.mod(r.theta_256 - inputs.theta_256, np.pi))
        d = np.minimum(d, np.pi - d)  # undirected: theta near 0 and near pi are one line
        assert d.max() < 1e-3
        np.testing.assert_allclose(r.confidence_256, inputs.confidence_256, atol=1e-4)


def test_grabcut_mask_is_a_function_of_the_photo(photo, inputs):
    """GrabCut (kept for comparison) draws from OpenCV's RNG; the mask must not depend on
    earlier calls."""
    from pipeline.photo.hairmask import auto_hair_mask

    first = auto_hair_mask(photo, inputs.face)
    for _ in range(2):
        np.testing.assert_array_equal(auto_hair_mask(photo, inputs.face), first)


def test_user_mask_wins_and_transform(photo):
    user = np.zeros(photo.shape[:2], np.uint8)
    user[20:120, 150:300] = 255
    r = preprocess(photo, user, transform=np.array([[0.5, 0.0, 10.0], [0.0, 0.5, 5.0]]), fine_size=256)
    assert r.face is None  # no detection needed with a transform and a mask
    corners = r.to_frame(np.array([[150.0, 20.0], [300.0, 120.0]]))
    (x0, y0), (x1, y1) = corners
    inside = r.mask_256[int(y0) + 2:int(y1) - 2, int(x0) + 2:int(x1) - 2]
    assert inside.all()
    assert r.mask_256.sum() == pytest.approx((x1 - x0) * (y1 - y0), rel=0.1)
    assert r.image_fine.shape == (256, 256, 3)


def test_aligned_input_gray_and_pil(photo, inputs):
    frame = cv2.resize(inputs.image_256, (512, 512), interpolation=cv2.INTER_LINEAR)
    mask = cv2.resize(inputs.mask_256.astype(np.uint8), (512, 512), interpolation=cv2.INTER_NEAREST)
    gray = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
    r = preprocess(gray, mask, aligned=True, fine_size=256)
    np.testing.assert_allclose(r.transform, [[0.5, 0, 0], [0, 0.5, 0]])
    assert (r.mask_256 == inputs.mask_256).mean() > 0.99
    assert r.image_256.shape == (256, 256, 3)
    PIL = pytest.importorskip("PIL.Image")
    r2 = preprocess(PIL.fromarray(frame), mask.astype(bool), aligned=True, fine_size=256)
    assert (r2.mask_256 == inputs.mask_256).mean() > 0.99


def test_debug_sheet(inputs, tmp_path):
    p = debug_sheet(inputs, tmp_path / "sheet.png")
    img = cv2.imread(str(p))
    assert img.shape == (512, 768, 3)
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".debug_sheet_")]


# ---------------------------------------------------------------- bad inputs
def test_bad_inputs(photo, tmp_path):
    with pytest.raises(ImageError, match="not an image"):
        preprocess([1, 2, 3])
    with pytest.raises(ImageError, match="not found"):
        preprocess(tmp_path / "missing.png")
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"this is not a png")
    with pytest.raises(ImageError, match="not a readable image"):
        preprocess(junk)
    with pytest.raises(ImageSizeError, match="empty"):
        preprocess(np.zeros((0, 10, 3), np.uint8))
    with pytest.raises(ImageSizeError, match="too small"):
        preprocess(np.zeros((32, 48, 3), np.uint8))
    nan = photo.astype(np.float32) / 255
    nan[5, 5, 0] = np.nan
    with pytest.raises(ImageError, match="NaN"):
        preprocess(nan)
    with pytest.raises(ImageError, match=r"\[0, 1\]"):
        preprocess(photo.astype(np.float32))
    with pytest.raises(ImageError, match="shape"):
        preprocess(np.zeros((100, 100, 5), np.uint8))
    with pytest.raises(MaskError, match="does not match"):
        preprocess(photo, np.ones((100, 100), bool))
    with pytest.raises(MaskError, match="empty"):
        preprocess(photo, np.zeros(photo.shape[:2], bool))
    with pytest.raises(ImageError, match="square"):
        preprocess(photo[:, :400], aligned=True)
    with pytest.raises(PreprocessError, match="2x3"):
        preprocess(photo, np.ones(photo.shape[:2], bool), transform=np.eye(2))


def test_no_face(photo):
    noise = np.random.default_rng(0).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    with pytest.raises(FaceNotFoundError, match="no face") as e:
        preprocess(noise)
    assert isinstance(e.value, NoFaceError) and isinstance(e.value, PreprocessError)
    assert "--aligned" in str(e.value) and "--mask" in str(e.value)
    with pytest.raises(FaceNotFoundError, match="face_index 3"):
        preprocess(photo, face_index=3)
