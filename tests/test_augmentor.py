"""6D and colour augmentation, checked against cv2 projections and hand-made geometry."""
import cv2
import numpy as np
import pytest

import synthesize
from augmentor.color import OPERATIONS, ColorAugmenter
from augmentor.six_dof import augment_6dof
from core.geometry import axis_angle_to_matrix, rotation_z
from generators.bop import BOPGenerator
from generators.occlusion import OcclusionGenerator

MIN_INSIDE = 0.95
INPUT_SIZE = 256


def _inside_fraction(points, mask):
    """Share of in-frame points within 1 px of the mask."""
    dilated = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    pixels = np.round(points).astype(int)
    height, width = mask.shape
    in_frame = (pixels[:, 0] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] >= 0) & (pixels[:, 1] < height)
    return dilated[pixels[in_frame, 1], pixels[in_frame, 0]].mean()


def _project(points, rotation, translation, camera_matrix):
    rotation_vector, _ = cv2.Rodrigues(np.asarray(rotation, np.float64))
    projected, _ = cv2.projectPoints(points.astype(np.float64), rotation_vector,
                                     np.asarray(translation, np.float64), camera_matrix, None)
    return projected.reshape(-1, 2)


def _check_augmented_projection(generator, image_index, angle):
    image, mask = generator.load_image(image_index), generator.load_mask(image_index)
    annotations, K = generator.load_annotations(image_index), generator.load_camera_matrix(image_index)
    rotations = axis_angle_to_matrix(annotations["rotations"])
    _, warped_mask, new_rotations, new_translations = augment_6dof(
        image, mask, rotations, annotations["translations"], K, angle, 1.0)
    checked = 0
    for k, label in enumerate(annotations["labels"]):
        value = annotations["mask_values"][k]
        region = warped_mask[..., value] > 0 if warped_mask.ndim == 3 else warped_mask > 0
        if region.sum() < 50:
            continue  # rotated out of the image
        points = _project(generator.model_points[label], new_rotations[k], new_translations[k], K)
        assert _inside_fraction(points, region) >= MIN_INSIDE, (image_index, k, angle)
        checked += 1
    assert checked > 0


@pytest.mark.parametrize("angle", [0.0, 37.0, 90.0, 215.0])
def test_augmented_pose_projects_onto_augmented_mask_real(lmo_sample, angle):
    generator = BOPGenerator(lmo_sample / "bop", train=False, input_size=INPUT_SIZE)
    for image_index in (0, 7):
        _check_augmented_projection(generator, image_index, angle)


@pytest.fixture(scope="module")
def synthetic_occlusion(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic") / "occlusion"
    synthesize.synthesize(root, layout="occlusion", num_objects=3, num_images=4, seed=2, train_fraction=0.5)
    return root


@pytest.mark.parametrize("angle", [23.0, 180.0, 301.0])
def test_augmented_pose_projects_onto_augmented_mask_synthetic(synthetic_occlusion, angle):
    generator = OcclusionGenerator(synthetic_occlusion, train=False, input_size=INPUT_SIZE)
    for image_index in range(generator.size()):
        _check_augmented_projection(generator, image_index, angle)


def test_rotation_z_matches_cv2_image_rotation():
    """A point rotated in 3D about the optical axis lands where cv2 moves its pixel (f_x = f_y)."""
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    point = np.array([[80.0, -45.0, 900.0]])
    for angle in (10.0, 90.0, 250.0):
        warp = cv2.getRotationMatrix2D((320.0, 240.0), angle, 1.0)
        pixel = _project(point, np.eye(3), np.zeros(3), K)[0]
        expected = warp @ np.append(pixel, 1.0)
        moved = _project(point @ rotation_z(angle).T, np.eye(3), np.zeros(3), K)[0]
        np.testing.assert_allclose(moved, expected, atol=1e-9)


@pytest.mark.parametrize("scale", [0.7, 1.0, 1.3])
def test_scale_changes_only_depth_and_keeps_rotation_orthonormal(scale):
    rng = np.random.default_rng(0)
    rotations = axis_angle_to_matrix(rng.uniform(-3, 3, size=(4, 3)))
    translations = np.column_stack([rng.uniform(-150, 150, (4, 2)), rng.uniform(500, 1500, 4)])
    K = np.array([[572.4114, 0, 325.2611], [0, 572.4114, 242.04899], [0, 0, 1]])
    image = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    angle = 63.0
    warped, _, new_rotations, new_translations = augment_6dof(
        image, np.zeros((480, 640), np.uint8), rotations, translations, K, angle, scale)
    assert warped.shape == image.shape
    np.testing.assert_allclose(new_translations[:, 2], translations[:, 2] / scale, rtol=0, atol=1e-9)
    theta = np.deg2rad(angle)
    # Hand-written in-plane rotation with the original's sign: right-handed by θ about the optical
    # axis, i.e. clockwise as displayed (y down).
    expected_xy = np.column_stack([np.cos(theta) * translations[:, 0] - np.sin(theta) * translations[:, 1],
                                   np.sin(theta) * translations[:, 0] + np.cos(theta) * translations[:, 1]])
    np.testing.assert_allclose(new_translations[:, :2], expected_xy, atol=1e-9)
    for rotation in new_rotations:
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
    # The object centre projects to where cv2 moved its pixel (exact for the centre, any f); the
    # original warps with OpenCV's angle -θ.
    warp = cv2.getRotationMatrix2D((K[0, 2], K[1, 2]), -angle, scale)
    for t, t_new in zip(translations, new_translations):
        before = _project(np.zeros((1, 3)), np.eye(3), t, K)[0]
        after = _project(np.zeros((1, 3)), np.eye(3), t_new, K)[0]
        np.testing.assert_allclose(after, warp @ np.append(before, 1.0), atol=1e-4)


def test_positive_angle_turns_the_picture_clockwise_as_displayed():
    """The original's meaning of the angle, by hand: at 90° a patch 60 px right of the principal
    point moves 60 px below it (x right, y down), and an object on the optical axis's right moves
    the same way in 3D (t_x -> t_y)."""
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    image = np.zeros((480, 640, 3), np.uint8)
    image[238:243, 378:383] = 255  # centred on (380, 240)
    mask = (image[..., 0] > 0).astype(np.uint8)
    warped, warped_mask, _, translations = augment_6dof(image, mask, np.eye(3)[None], np.array([[60.0, 0, 500.0]]),
                                                        K, 90.0, 1.0)  # fmt: skip
    rows, columns = np.nonzero(warped_mask)
    assert (columns.mean(), rows.mean()) == pytest.approx((320.0, 300.0), abs=0.5)
    assert warped[300, 320].min() == 255 and warped[240, 380].max() == 0
    np.testing.assert_allclose(translations, [[0.0, 60.0, 500.0]], atol=1e-9)


def test_mask_values_survive_warp():
    mask = np.zeros((480, 640), np.uint8)
    mask[100:200, 100:250] = 21
    mask[250:300, 300:400] = 234
    _, warped, _, _ = augment_6dof(np.zeros((480, 640, 3), np.uint8), mask, np.eye(3)[None], np.array([[0, 0, 1.0]]),
                                   np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), 33.0, 1.1)
    assert set(np.unique(warped)) == {0, 21, 234}
    stack = np.stack([mask == 21, mask == 234, mask == 0], axis=-1).astype(np.uint8)
    _, warped_stack, _, _ = augment_6dof(np.zeros((480, 640, 3), np.uint8), stack, np.eye(3)[None],
                                         np.array([[0, 0, 1.0]]),
                                         np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), 33.0, 1.1)
    assert warped_stack.shape == (480, 640, 3)
    np.testing.assert_array_equal(warped_stack[..., 0] > 0, warped == 21)


def test_generator_drops_objects_that_leave_and_keeps_sample_when_all_leave(synthetic_occlusion, monkeypatch):
    generator = OcclusionGenerator(synthetic_occlusion, train=True, input_size=INPUT_SIZE, color_augmentation=False)
    original = generator.load_annotations(0)
    from generators import common

    # Scale 0.7 about a far-away principal point pushes everything out: the sample stays as it was.
    def far_away(image, mask, rotations, translations, camera_matrix, angle, scale):
        K = camera_matrix.copy()
        K[0, 2] = 10_000.0
        return augment_6dof(image, mask, rotations, translations, K, angle, scale)

    monkeypatch.setattr(common, "augment_6dof", far_away)
    sample = generator.load_sample(0)
    assert sample["augmentation"] is None
    np.testing.assert_array_equal(sample["annotations"]["bboxes"], original["bboxes"])


# --- colour --------------------------------------------------------------------------------


def _photo():
    rng = np.random.default_rng(1)
    gradient = np.linspace(0, 255, 96, dtype=np.float64)
    image = np.stack([np.add.outer(gradient, gradient) / 2, np.tile(gradient, (96, 1)), rng.uniform(0, 255, (96, 96))], -1)
    return image.astype(np.uint8)


def test_color_augmentation_is_reproducible_and_varies():
    augmenter = ColorAugmenter()
    image = _photo()
    outputs = [augmenter(image, np.random.default_rng(seed)) for seed in range(12)]
    for seed in range(12):
        np.testing.assert_array_equal(augmenter(image, np.random.default_rng(seed)), outputs[seed])
    assert all(output.shape == image.shape and output.dtype == np.uint8 for output in outputs)
    assert sum(not np.array_equal(output, image) for output in outputs) >= 10


def test_color_draws_follow_the_paper_ranges():
    augmenter = ColorAugmenter()
    draws = [augmenter.draw(np.random.default_rng(seed)) for seed in range(2000)]
    skipped = sum(draw is None for draw in draws)
    assert 15 <= skipped <= 70  # p = 0.02 of 2000 = 40
    kept = [draw for draw in draws if draw is not None]
    assert {len(names) for names, _ in kept} == {1, 2, 3}
    assert {magnitude for _, magnitude in kept} == set(range(1, 15))
    assert {name for names, _ in kept for name in names} == set(OPERATIONS)
    assert all(len(set(names)) == len(names) for names, _ in kept)


def test_noise_has_the_paper_scale():
    """Channel-wise noise with standard deviation m / 100 * 255."""
    augmenter = ColorAugmenter(num_operations_range=(1, 1), magnitude_range=(6, 6), skip_probability=0.0,
                               operations=["noise"])
    image = np.full((200, 200, 3), 128, np.uint8)
    noisy = augmenter(image, np.random.default_rng(0)).astype(np.float64) - 128
    assert noisy.std() == pytest.approx(6 / 100 * 255, rel=0.05)
    # Independent per channel: the channels are uncorrelated.
    assert abs(np.corrcoef(noisy[..., 0].ravel(), noisy[..., 1].ravel())[0, 1]) < 0.05


def test_every_operation_changes_a_photo_without_moving_it():
    image = _photo()
    for name in OPERATIONS:
        if name in ("solarize",):
            continue  # at low magnitude the threshold is above every pixel
        augmenter = ColorAugmenter(num_operations_range=(1, 1), magnitude_range=(14, 14), skip_probability=0.0,
                                   operations=[name])
        output = augmenter(image, np.random.default_rng(0))
        assert output.shape == image.shape and not np.array_equal(output, image), name
    invert = ColorAugmenter((1, 1), (5, 5), 0.0, operations=["invert"])
    np.testing.assert_array_equal(invert(image, np.random.default_rng(0)), 255 - image)
