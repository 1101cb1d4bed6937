"""bench/bench_real_image.py: photo variants against analytic references, and the bench's
numbers against the pipeline's own report."""
import numpy as np
import pytest
from skimage.filters import gaussian

from tests.script_loader import load_script

bench = load_script("bench/bench_real_image.py", "bench_real_image")


def _blob(h=120, w=160, x0=110.0, y0=40.0, sigma=2.5):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    g = 250.0 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * sigma ** 2))
    return np.repeat(np.rint(g).astype(np.uint8)[..., None], 3, axis=2)


def _centroid(img):
    m = img[..., 0].astype(np.float64)
    yy, xx = np.mgrid[0:m.shape[0], 0:m.shape[1]]
    return (m * xx).sum() / m.sum(), (m * yy).sum() / m.sum()


@pytest.mark.parametrize("name,angle,scale", [("rot+6", 6.0, 1.0), ("rot-6", -6.0, 1.0),
                                              ("zoom0.85", 0.0, 0.85), ("zoom1.1", 0.0, 1.1)])
def test_geometric_variants_move_a_blob_as_a_rotation_about_the_centre(name, angle, scale):
    img = _blob()
    h, w = img.shape[:2]
    cx, cy = (w - 1) / 2, (h - 1) / 2
    x0, y0 = _centroid(img)
    t = np.deg2rad(angle)  # counter-clockwise on screen, image y pointing down
    dx, dy = x0 - cx, y0 - cy
    ex = cx + scale * (np.cos(t) * dx + np.sin(t) * dy)
    ey = cy + scale * (-np.sin(t) * dx + np.cos(t) * dy)
    out = bench.make_variant(img, name)
    assert out.shape == img.shape and out.dtype == np.uint8
    x1, y1 = _centroid(out)
    assert abs(x1 - ex) < 0.3 and abs(y1 - ey) < 0.3, (x1, y1, ex, ey)
    if name == "rot+6":  # a blob right of and above the centre moves up when turned counter-clockwise
        assert y1 < y0


def test_photometric_variants_and_mirror_match_numpy():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (40, 56, 3), dtype=np.uint8)
    np.testing.assert_array_equal(bench.make_variant(img, "orig"), img)
    np.testing.assert_array_equal(bench.make_variant(img, "flip"), img[:, ::-1])
    ref = np.clip(np.rint(255 * (img / 255.0) ** 0.7), 0, 255)
    np.testing.assert_array_equal(bench.make_variant(img, "gamma0.7"), ref)
    blob = _blob()
    ref_blur = gaussian(blob.astype(np.float64), sigma=1.5, channel_axis=-1, preserve_range=True,
                        truncate=4.0)
    got = bench.make_variant(blob, "blur1.5").astype(np.float64)
    assert np.abs(got - ref_blur).max() <= 1.5
    assert got.max() < blob.max()


def test_bad_variant_and_bad_image_are_named():
    img = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="unknown variant 'sepia'"):
        bench.make_variant(img, "sepia")
    with pytest.raises(ValueError, match="uint8 RGB"):
        bench.make_variant(img.astype(np.float32), "flip")
    with pytest.raises(ValueError, match="cannot read image"):
        bench.read_rgb("/nonexistent/photo.png")
    with pytest.raises(SystemExit):
        bench.main(["--variants", "orig,sepia"])
    from pipeline.job.run import RunError

    with pytest.raises(RunError, match="weights file not found"):
        bench.run_bench(["/nonexistent/weights"], variants=["orig"], progress=False)


def test_bench_reports_what_the_pipeline_reports(tmp_path):
    """The bench's 'orig' row is the main job's real-image metric of the networks (the job
    without the photo fit and curl, which would blur a comparison of weights); two copies of
    the same weights give identical rows (the run is deterministic), so neither wins a
    variant."""
    from pipeline.job.run import EXAMPLE_IMAGE, run

    weights = str(bench.ROOT / "weights")
    copy = tmp_path / "same_weights"
    copy.symlink_to(weights, target_is_directory=True)
    with pytest.raises(ValueError, match="given twice"):
        bench.run_bench([weights, weights], variants=["orig"])
    res = bench.run_bench([weights, str(copy)], variants=["orig"], n_strands=1500, device="cpu",
                          progress=False)
    ref = run(bench.read_rgb(EXAMPLE_IMAGE), n_strands=1500, device="cpu", previews=False, fit=False,
              curl="none").report
    row = res["results"][weights]["orig"]
    assert row["orientation_l1"] == pytest.approx(ref["metrics"]["orientation_l1"], abs=1e-9)
    assert row["angle_error_deg"] == pytest.approx(ref["metrics"]["angle_error_deg"], abs=1e-9)
    assert row["occupied_voxels"] == ref["occupied_voxels"]
    assert 0.0 < row["orientation_l1"] < 2.0
    assert res["results"][str(copy)]["orig"]["orientation_l1"] == row["orientation_l1"]
    for w in (weights, str(copy)):
        s = res["summary"][w]
        assert s["orientation_l1_mean"] == pytest.approx(row["orientation_l1"])
        assert s["variants_better_than_first"] == 0
    md = bench.to_markdown(res)
    assert f"{row['orientation_l1']:.3f}" in md and "0 of 1" in md


def test_bench_flip_average_both_ways():
    """--flip-average both: the one-pass rows are the main job run with flip_average=False,
    the averaged rows the default main job; an unknown mode is refused."""
    from pipeline.job.run import EXAMPLE_IMAGE, run

    weights = str(bench.ROOT / "weights")
    with pytest.raises(ValueError, match="flip_average must be"):
        bench.run_bench([weights], variants=["orig"], flip_average="sometimes", progress=False)
    res = bench.run_bench([weights], variants=["orig"], n_strands=800, device="cpu", progress=False,
                          flip_average="both")
    on, off = f"{weights} (flip-averaged)", f"{weights} (one pass)"
    assert set(res["results"]) == {on, off} and res["flip_average"] == "both"
    img = bench.read_rgb(EXAMPLE_IMAGE)
    for key, flip in ((on, True), (off, False)):
        ref = run(img, n_strands=800, device="cpu", previews=False, flip_average=flip, fit=False,
                  curl="none").report
        assert ref["flip_average"] is flip
        row = res["results"][key]["orig"]
        assert row["orientation_l1"] == pytest.approx(ref["metrics"]["orientation_l1"], abs=1e-9)
        assert row["occupied_voxels"] == ref["occupied_voxels"]
    assert res["results"][on]["orig"]["occupied_voxels"] != res["results"][off]["orig"]["occupied_voxels"]
