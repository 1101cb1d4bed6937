"""The real-photo front end: landmark alignment, the segmenter's mask, input warnings,
alignment from the mask, mask.png / preprocess.png / strict report.json, the photo bench.

Real photos from ``../shared/data/hairseg`` (skipped when that folder is absent) and the
shipped example portrait. Tests that need the trained segmenter use ``weights/hairseg.pt``
(skipped without it, failing under HDHAIR_REQUIRE_EXTRAS=1)."""
import json
import math
import pathlib
import sys

import cv2
import numpy as np
import pytest
from extras import shared_data

from pipeline.paths import EXAMPLE_IMAGE
from pipeline.photo.checks import input_warnings, strict_json
from pipeline.photo.face import FaceBox, alignment_transform, bust_eye_pixels, detect_faces, find_face
from pipeline.photo.mask_align import mask_alignment_transform, measure_mask
from pipeline.photo.preprocess import FaceNotFoundError, load_photo, preprocess

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = shared_data("hairseg")
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real photos with hair masks not found at {DATA}")

#: eye centres of the example portrait, measured by hand on an 8x zoom with a 5 px grid
#: (middle of the visible eye between its corners, continuous pixel coordinates).
EXAMPLE_EYES = np.array([[203.5, 101.5], [246.5, 103.5]])
EYE_TOL_PX = 3.0


def _photo_and_mask(split: str, name: str):
    photo = load_photo(DATA / split / "test" / f"{name}.jpg")
    gt = cv2.imread(str(DATA / split / "test" / f"{name}_hair.png"), cv2.IMREAD_GRAYSCALE) > 127
    return photo, gt


def _rotate(img: np.ndarray, deg: float):
    """Rotate about the image centre (counter-clockwise on screen); returns the image and the
    2x3 map of continuous pixel coordinates."""
    h, w = img.shape[:2]
    A = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), deg, 1.0)  # continuous centre: exact for x + 0.5 maps
    Mcv = A.copy()
    Mcv[:, 2] = A[:, 2] + A[:, :2] @ np.array([0.5, 0.5]) - 0.5
    out = cv2.warpAffine(img, Mcv, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out, A


@pytest.fixture(scope="module")
def segmenter_weights():
    from extras import missing

    from pipeline.paths import HAIRSEG_WEIGHTS

    if not HAIRSEG_WEIGHTS.is_file():
        missing(f"the shipped hair segmenter {HAIRSEG_WEIGHTS} is not there")
    return HAIRSEG_WEIGHTS


# ---------------------------------------------------------------- landmarks and alignment
def test_landmark_eyes_match_hand_measured_eyes():
    portrait = load_photo(EXAMPLE_IMAGE)
    face = find_face(portrait)
    np.testing.assert_allclose(face.eye_points(), EXAMPLE_EYES, atol=EYE_TOL_PX)
    assert face.landmarks.shape == (5, 2)
    nose = face.nose  # the nose bottom lies below the eye line, between the eyes
    assert EXAMPLE_EYES[0, 0] < nose[0] < EXAMPLE_EYES[1, 0] and nose[1] > EXAMPLE_EYES[:, 1].max() + 15
    # the alignment maps the hand-measured eyes onto the bust's eyes
    M = alignment_transform(face, 256)
    got = EXAMPLE_EYES @ M[:, :2].T + M[:, 2]
    assert np.abs(got - bust_eye_pixels(256)).max() < EYE_TOL_PX * 256 / 512 * 2


@pytest.mark.parametrize("deg", [-12.0, 8.0])
def test_alignment_undoes_roll(deg):
    """Rotate the portrait: the detected eyes follow the rotated hand-measured eyes and the
    alignment still puts them on the bust's eyes (the roll is compensated)."""
    portrait = load_photo(EXAMPLE_IMAGE)
    rot, A = _rotate(portrait, deg)
    eyes = EXAMPLE_EYES @ A[:, :2].T + A[:, 2]
    face = find_face(rot)
    np.testing.assert_allclose(face.eye_points(), eyes, atol=EYE_TOL_PX)
    assert face.roll_deg == pytest.approx(find_face(portrait).roll_deg - deg, abs=2.0)
    M = alignment_transform(face, 256)
    assert np.abs(eyes @ M[:, :2].T + M[:, 2] - bust_eye_pixels(256)).max() < 2.0
    # the same photo pixels land on the same frame pixels as without the rotation
    M0 = alignment_transform(find_face(portrait), 256)
    np.testing.assert_allclose((M @ np.vstack([A, [0, 0, 1]]))[:, :2], M0[:, :2], atol=0.02)


def test_eyes_stable_under_mirroring():
    portrait = load_photo(EXAMPLE_IMAGE)
    W = portrait.shape[1]
    e = find_face(portrait).eye_points()
    m = find_face(np.ascontiguousarray(portrait[:, ::-1])).eye_points()
    mirrored = np.stack([W - m[:, 0], m[:, 1]], 1)[::-1]  # back to the original's pixels, image-left first
    np.testing.assert_allclose(mirrored, e, atol=EYE_TOL_PX)


def test_largest_face_first_and_face_index():
    portrait = load_photo(EXAMPLE_IMAGE)
    big = cv2.resize(portrait[30:280, 130:330], None, fx=1.3, fy=1.3, interpolation=cv2.INTER_LINEAR)
    canvas = np.full((512, 512 + big.shape[1], 3), 200, np.uint8)
    canvas[:, :512] = portrait
    canvas[50:50 + big.shape[0], 512:] = big
    faces = detect_faces(canvas)
    assert len(faces) == 2 and faces[0].w > 1.2 * faces[1].w
    assert faces[0].x > 512 and faces[1].x < 512
    assert find_face(canvas, face_index=1).x < 512


@needs_data
def test_no_face_error_names_aligned_and_mask():
    back, _ = _photo_and_mask("figaro1k", "fig_00010")  # the back of a head
    with pytest.raises(FaceNotFoundError) as e:
        preprocess(back)
    assert "--aligned" in str(e.value) and "--mask" in str(e.value)


# ---------------------------------------------------------------- alignment from the mask
@needs_data
def test_mask_only_alignment_when_no_face():
    back, gt = _photo_and_mask("figaro1k", "fig_00010")
    r = preprocess(back, gt, fine_size=256)
    assert r.face is None and r.aligned_by == "mask"
    assert [w["code"] for w in r.warnings][:1] == ["no_face"]
    top, cx, width = measure_mask(r.mask_256)
    assert abs(top - 38.0) < 2.0 and abs(cx - 128.0) < 2.0 and width == pytest.approx(65.0, rel=0.05)


@needs_data
def test_mask_alignment_lands_near_the_landmark_alignment():
    """On LFW photos with a face, aligning from the ground-truth mask alone puts the eyes
    (median over the photos) within 16 px of the bust's eyes in the 256 frame (interocular
    22.6 px) and keeps the scale within 30 %."""
    files = sorted((DATA / "lfw" / "test").glob("*.jpg"))[::50]
    errs, scales = [], []
    be = bust_eye_pixels(256)
    for f in files:
        photo = load_photo(f)
        gt = cv2.imread(str(f.with_name(f.stem + "_hair.png")), cv2.IMREAD_GRAYSCALE) > 127
        faces = detect_faces(photo)
        if not faces or not gt.any():
            continue
        M = mask_alignment_transform(gt)
        e = faces[0].eye_points() @ M[:, :2].T + M[:, 2]
        errs.append(np.hypot(*(e.mean(0) - be.mean(0))))
        scales.append(np.hypot(*(e[1] - e[0])) / np.hypot(*(be[1] - be[0])))
    assert len(errs) >= 6
    assert np.median(errs) < 16.0, errs
    assert 0.7 < np.median(scales) < 1.3, scales


# ---------------------------------------------------------------- warnings
def _face(portrait=None):
    return find_face(load_photo(EXAMPLE_IMAGE) if portrait is None else portrait)


def _head_mask(shape, face, grow=1.0):
    """A plausible hair cap: an ellipse over the top of the head."""
    m = np.zeros(shape, np.uint8)
    cx, cy = face.center
    cv2.ellipse(m, (int(cx), int(face.y + 0.1 * face.h)), (int(0.75 * face.w * grow), int(0.6 * face.h * grow)),
                0, 0, 360, 1, -1)
    return m.astype(bool)


def test_plausible_inputs_give_no_warning():
    portrait = load_photo(EXAMPLE_IMAGE)
    face = _face(portrait)
    assert input_warnings(_head_mask(portrait.shape[:2], face), face) == []


def test_mask_area_warnings():
    portrait = load_photo(EXAMPLE_IMAGE)
    face = _face(portrait)
    tiny = np.zeros(portrait.shape[:2], bool)
    tiny[60:68, 215:223] = True
    assert [w["code"] for w in input_warnings(tiny, face)] == ["mask_area"]
    assert "small" in input_warnings(tiny, face)[0]["message"]
    huge = np.ones(portrait.shape[:2], bool)
    huge[-1] = False  # touches three borders too
    codes = [w["code"] for w in input_warnings(huge, face)]
    assert "mask_area" in codes and "mask_border" in codes


def test_mask_border_warning():
    portrait = load_photo(EXAMPLE_IMAGE)
    face = _face(portrait)
    m = _head_mask(portrait.shape[:2], face)
    m[:3, 100:400] = True  # a strip along the top, then down both sides (upper half)
    m[:200, :3] = True
    assert "mask_border" not in [w["code"] for w in input_warnings(m, face)]  # two sides only
    m[:200, -3:] = True
    w = [w for w in input_warnings(m, face) if w["code"] == "mask_border"]
    assert len(w) == 1 and "top, left, right" in w[0]["message"]


def test_small_face_warning_through_preprocess():
    portrait = load_photo(EXAMPLE_IMAGE)
    face = _face(portrait)
    mask = _head_mask(portrait.shape[:2], face)
    s = 0.5
    small = cv2.resize(portrait, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    small_mask = cv2.resize(mask.astype(np.uint8), small.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
    r = preprocess(small, small_mask, fine_size=256)
    assert r.face is not None and r.face.size < 80
    assert "small_face" in [w["code"] for w in r.warnings]
    assert "small_face" not in [w["code"] for w in preprocess(portrait, mask, fine_size=256).warnings]


@needs_data
def test_yaw_warning_on_a_turned_head():
    turned, gt = _photo_and_mask("lfw", "lfw_Joe_Torre_0002")  # head turned to his left
    face = find_face(turned)
    assert abs(face.yaw_deg) > 30
    assert "yaw" in [w["code"] for w in input_warnings(gt, face)]
    frontal = _face()
    assert abs(frontal.yaw_deg) < 10
    # a constructed face whose nose sits half an interocular distance off the eye midpoint
    lm = frontal.landmarks.copy()
    lm[4, 0] += 0.5 * frontal.interocular
    shifted = FaceBox(frontal.x, frontal.y, frontal.w, frontal.h, lm)
    assert shifted.yaw_deg > 30


# ---------------------------------------------------------------- strict JSON
def test_strict_json_replaces_nan_with_null_and_a_reason():
    from pipeline.job.run import strict_report

    rep = strict_report({"metrics": {"orientation_l1": float("nan"), "angle_error_deg": np.float32(3.5)},
                         "bad": [1.0, float("inf")], "n": np.int64(3)})
    text = json.dumps(rep, allow_nan=False)
    back = json.loads(text)
    assert back["metrics"]["orientation_l1"] is None and back["metrics"]["angle_error_deg"] == 3.5
    assert back["bad"] == [1.0, None] and back["n"] == 3
    assert "nothing to score" in back["null_reasons"]["metrics.orientation_l1"]
    assert set(back["null_reasons"]) == {"metrics.orientation_l1", "bad[1]"}
    assert strict_json({"x": [math.nan]}) == {"x": [None]}


# ---------------------------------------------------------------- run outputs
@needs_data
def test_run_writes_mask_png_preprocess_png_and_strict_report(tmp_path):
    from pipeline.job.run import run

    photo_path = DATA / "lfw" / "test" / "lfw_Aaron_Peirsol_0001.jpg"
    gt_path = photo_path.with_name(photo_path.stem + "_hair.png")
    out = tmp_path / "out"
    res = run(str(photo_path), mask=str(gt_path), out_dir=out, grower="trace", n_strands=300, device="cpu",
              previews=False, formats=("npz",))
    photo = cv2.imread(str(photo_path))
    gt = cv2.imread(str(gt_path), cv2.IMREAD_GRAYSCALE)
    m = cv2.imread(str(out / "mask.png"), cv2.IMREAD_UNCHANGED)
    assert m.shape == photo.shape[:2] and m.dtype == np.uint8
    assert set(np.unique(m)) <= {0, 255}
    np.testing.assert_array_equal(m > 0, gt > 127)  # the user's mask, back in the photo's pixels
    sheet = cv2.imread(str(out / "preprocess.png"))
    assert sheet.shape == (512, 768, 3)
    text = (out / "report.json").read_text()
    rep = json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in report.json"))
    assert rep["warnings"] == [] and rep["face_found"] and rep["mask_source"] == "user"
    assert rep["aligned_by"] == "face" and len(rep["face"]["eyes_xy"]) == 2
    assert res.files["mask.png"] == out / "mask.png"
    # mask.png goes back in through --mask unchanged
    r2 = preprocess(str(photo_path), str(out / "mask.png"), fine_size=256)
    np.testing.assert_array_equal(r2.mask_photo, gt > 127)


@needs_data
def test_segmenter_mask_in_the_photos_pixels(segmenter_weights):
    from nets.hairseg import load_hairseg, segment_hair

    photo, gt = _photo_and_mask("lfw", "lfw_Aaron_Peirsol_0001")
    r = preprocess(photo, fine_size=256)
    assert r.mask_source == "segmenter" and r.mask_photo.shape == photo.shape[:2]
    # the kept mask is a subset of the thresholded probability plus filled holes
    prob = segment_hair(load_hairseg(segmenter_weights), photo)
    raw = prob >= 0.5
    assert (r.mask_photo & ~raw).sum() <= 0.01 * r.mask_photo.sum() + 1
    inter = (r.mask_photo & gt).sum()
    assert inter / (r.mask_photo | gt).sum() > 0.5  # the segmenter finds this man's hair


# ---------------------------------------------------------------- the bench
def _bench_photos():
    sys.path.insert(0, str(ROOT / "bench"))
    import bench_photos

    return bench_photos


def _two_lfw_photos(tmp_path):
    """A folder with two LFW test photos and their masks -> (folder, names)."""
    import shutil

    folder = tmp_path / "set" / "photos"
    folder.mkdir(parents=True)
    names = ["lfw_Aaron_Peirsol_0001", "lfw_Joe_Torre_0002"]
    for n in names:
        for suffix in (".jpg", "_hair.png"):
            shutil.copy(DATA / "lfw" / "test" / f"{n}{suffix}", folder / f"{n}{suffix}")
    return folder, names


@needs_data
def test_bench_masks_only_on_two_photos(tmp_path, segmenter_weights):
    bench_photos = _bench_photos()
    folder, names = _two_lfw_photos(tmp_path)
    out = tmp_path / "b.json"
    sheet = tmp_path / "sheet.png"
    assert bench_photos.main(["--photos", str(folder), "--masks-only", "--grabcut", "--json", str(out),
                              "--sheet", str(sheet)]) == 0
    res = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"bare {c}"))
    rows = res["rows"]
    assert [r["photo"] for r in rows] == [n + ".jpg" for n in names]
    from pipeline.photo.segment import auto_hair_mask

    for r, n in zip(rows, names):
        photo, gt = _photo_and_mask("lfw", n)
        mask = auto_hair_mask(photo, find_face(photo), weights=segmenter_weights)
        iou = (mask & gt).sum() / (mask | gt).sum()
        assert r["face_found"] and r["mask"]["iou"] == pytest.approx(iou, abs=1e-9)
        assert r["mask_grabcut"] is not None and "run_auto" not in r
    assert "yaw" in rows[1]["warnings"]
    assert res["summary"]["all"]["mask.iou"]["n"] == 2
    assert res["summary"]["all"]["face_found"]["mean"] == 1.0
    assert cv2.imread(str(sheet)).shape[:2] == (192, 8 * 192)


@needs_data
def test_bench_resume_keeps_done_photos_and_refuses_other_settings(tmp_path, segmenter_weights):
    bench_photos = _bench_photos()
    folder, names = _two_lfw_photos(tmp_path)
    out = tmp_path / "b.json"
    args = ["--photos", str(folder), "--masks-only", "--json", str(out)]
    assert bench_photos.main(args) == 0
    full = json.loads(out.read_text())
    assert full["complete"] is True
    # an interrupted run: only the first photo is on record, marked with a sentinel
    part = dict(full, complete=False, rows=[dict(full["rows"][0], sentinel=1)])
    out.write_text(json.dumps(part))
    assert bench_photos.main(args + ["--resume"]) == 0
    res = json.loads(out.read_text())
    assert res["complete"] is True and [r["photo"] for r in res["rows"]] == [n + ".jpg" for n in names]
    assert res["rows"][0].get("sentinel") == 1 and "sentinel" not in res["rows"][1]  # kept, not re-run
    assert res["rows"][1]["mask"]["iou"] == pytest.approx(full["rows"][1]["mask"]["iou"], abs=1e-12)
    assert res["summary"]["all"]["mask.iou"]["n"] == 2
    with pytest.raises(ValueError, match="other settings.*limit"):
        bench_photos.main(args + ["--resume", "--limit", "1"])


def _face_at(eye_l, eye_r, nose):
    """A FaceBox with its eye corners 10 px either side of the given eye centres."""
    from pipeline.photo.face import FaceBox

    el, er = np.asarray(eye_l, float), np.asarray(eye_r, float)
    d = (er - el) / np.linalg.norm(er - el) * 10
    lm = np.array([el - d, el + d, er - d, er + d, nose], float)
    return FaceBox(60.0, 60.0, 140.0, 160.0, lm)


def test_face_interior_covers_eyes_nose_mouth_not_forehead_and_follows_roll():
    from pipeline.photo.segment import face_interior

    f = _face_at((100, 120), (160, 120), (130, 160))  # interocular 60 px, nose 40 px below the eyes
    z = face_interior((300, 300), f)
    for x, y in [(100, 120), (160, 120), (130, 160), (130, 185), (130, 215)]:  # eyes, nose, mouth, chin
        assert z[y, x], (x, y)
    for x, y in [(130, 90), (130, 240), (50, 140), (215, 140)]:  # forehead, below the chin, beside the face
        assert not z[y, x], (x, y)
    # rolled 90 degrees (eye line vertical, the face pointing image-left): the zone turns with it
    r = face_interior((300, 300), _face_at((150, 100), (150, 160), (110, 130)))
    assert r[130, 110] and r[130, 85] and not r[130, 200] and not r[130, 160 + 60]
    assert not face_interior((50, 50), None).any()


def test_auto_mask_clears_the_face_interior_but_keeps_the_hair():
    """A probability map with a hair cap and 'hair' on the eyes and mouth (what a dark-featured
    face can give): the cap stays, eyes and mouth go."""
    from pipeline.photo.segment import auto_hair_mask

    f = _face_at((100, 120), (160, 120), (130, 160))
    prob = np.zeros((300, 300), np.float32)
    prob[30:100, 60:200] = 1.0       # cap above the brows
    prob[100:125, 90:110] = 1.0      # left eye, touching the cap
    prob[180:190, 115:145] = 1.0     # mouth
    m = auto_hair_mask(np.zeros((300, 300, 3), np.uint8), f, probability=prob)
    assert m[30:95, 60:200].all()
    assert not m[112:125, 95:105].any() and not m[180:190, 115:145].any()


def test_auto_mask_drops_dark_collars_under_the_chin_but_keeps_long_hair():
    """Parts that start below the chin (a collar, a dark neck ring) are not the head's hair;
    long hair that falls past the chin from the scalp is."""
    from pipeline.photo.segment import auto_hair_mask

    f = _face_at((100, 120), (160, 120), (130, 160))   # box rows 60-220: chin at 220
    prob = np.zeros((320, 300), np.float32)
    prob[30:100, 40:220] = 1.0       # cap
    prob[30:300, 40:60] = 1.0        # a lock from the cap down past the chin
    prob[230:260, 90:200] = 1.0      # collar just under the chin, inside the head ellipse
    m = auto_hair_mask(np.zeros((320, 300, 3), np.uint8), f, probability=prob)
    assert m[30:90, 60:220].all() and m[30:300, 40:60].all()
    assert not m[230:260, 90:200].any()
