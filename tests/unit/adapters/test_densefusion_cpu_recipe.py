"""The DenseFusion-style host's CPU-recipe options: ``head="coordinates"`` (the host's, or the
wrapped host's, per-point features through the dense coordinate head and its rigid fit, the
PR-GCN loss of that head, the colour skip, the refiner on the fitted estimate) and
``xyz_scale`` (the geometry branch sees centred points in 0.1 m units)."""

from __future__ import annotations

import pytest
import torch
from df_samples import NUM_POINTS, batch_of, build
from prgcn_modules.adapters.densefusion import VARIANTS, DenseFusionPoseModel

from prgcn_modules.engine.build import forward_batch
from prgcn_modules.errors import InputError
from prgcn_modules.losses import coordinate_loss, pose_distances, vote_loss
from prgcn_modules.nn.heads import CoordinateHeadOutput
from prgcn_modules.ops import quaternion_to_matrix

COORDS = dict(head="coordinates", colour_skip=True, coordinate_weight=10.0)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_fits_its_coordinates_and_trains_the_coordinate_head(variant):
    model = build(variant, **COORDS)
    batch = batch_of(range(3))
    output = forward_batch(model, batch)
    assert output.coordinates.shape == (3, NUM_POINTS, 3)
    assert output.rotation is output.estimate_rotation and output.refinement is None
    eye = torch.eye(3).expand(3, 3, 3)
    torch.testing.assert_close(output.rotation @ output.rotation.mT, eye, atol=1e-5, rtol=0)
    assert torch.all(torch.linalg.det(output.rotation) > 0.99)
    # every point carries the fit's rotation; the translations are the points' votes
    repeated = quaternion_to_matrix(output.point_quaternions)
    torch.testing.assert_close(
        repeated, output.rotation[:, None].expand_as(repeated), atol=1e-5, rtol=0
    )
    shares = output.confidence / output.confidence.sum(1, keepdim=True)
    mean_vote = (shares[..., None] * output.point_translations).sum(1)
    torch.testing.assert_close(output.translation, mean_vote, atol=1e-6, rtol=1e-5)
    losses = model.loss(output, batch)
    losses.total.backward()
    head = model.coordinate_head
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())
    host = model.net if not hasattr(model.net, "host") else model.net.host
    for name in ("conv1_r", "conv4_t", "conv4_c"):  # DenseFusion's own heads stay out
        assert all(p.grad is None for p in getattr(host, name).parameters())
    assert all(p.grad is not None for p in host.cnn.parameters() if p.requires_grad)


def test_the_loss_is_the_fitted_pose_distance_plus_the_weighted_dense_terms():
    model = build("densefusion", **COORDS)
    batch = batch_of(range(4))
    output = forward_batch(model, batch)
    losses = model.loss(output, batch)
    distances = pose_distances(
        output.estimate_rotation,
        output.estimate_translation,
        batch["model_points"],
        batch["target"],
        batch["symmetric"],
    )
    dense = coordinate_loss(
        output.coordinates,
        batch["points"],
        batch["rotation"],
        batch["translation"],
        batch["symmetric"],
    ) + vote_loss(output.point_translations, batch["translation"])
    torch.testing.assert_close(losses.estimator, distances.mean() + 10.0 * dense)
    torch.testing.assert_close(losses.distance, distances.mean())
    torch.testing.assert_close(losses.pose, losses.estimator)  # the refiner has not started


class _TruthHead(torch.nn.Module):
    """A coordinate head that returns the batch's exact coordinates and votes."""

    def __init__(self, batch):
        super().__init__()
        self.batch = batch

    def forward(self, features, points, obj_index):
        b = self.batch
        truth = (points - b["translation"][:, None]) @ b["rotation"]  # Rᵀ (p − t)
        votes = b["translation"][:, None].expand_as(points)
        confidence = torch.ones(points.shape[:2])
        return CoordinateHeadOutput(truth, confidence, b["rotation"], b["translation"], votes)


def test_exact_coordinates_give_the_true_pose_and_a_zero_loss():
    model = build("densefusion", **COORDS)
    batch = batch_of(range(3))
    batch = {**batch, "symmetric": torch.zeros(3, dtype=torch.bool)}  # ADD everywhere
    model.coordinate_head = _TruthHead(batch)
    output = forward_batch(model, batch)
    torch.testing.assert_close(output.rotation, batch["rotation"])
    losses = model.loss(output, batch)
    assert float(losses.estimator) < 1e-6


def test_the_colour_skip_widens_the_head_and_the_chosen_pixels_colour_reaches_it():
    plain = build("densefusion", head="coordinates")
    skip = build("densefusion", **COORDS)
    assert plain.coordinate_head.in_channels == 1408
    assert skip.coordinate_head.in_channels == 1411
    seen = {}

    def keep(module, args):
        seen["features"] = args[0]

    skip.coordinate_head.register_forward_pre_hook(keep)
    batch = batch_of([0])
    forward_batch(skip.eval(), batch)
    b, w = 0, batch["rgb_crop"].shape[-1]
    pixel = int(batch["choose"][b, 5])
    colour = batch["rgb_crop"][b, :, pixel // w, pixel % w] - 0.5
    torch.testing.assert_close(seen["features"][b, 5, -3:], colour)


def test_bad_head_options_are_refused_naming_them():
    with pytest.raises(InputError, match="head"):
        build("densefusion", head="votes")
    with pytest.raises(InputError, match="colour_skip needs head='coordinates'"):
        build("densefusion", colour_skip=True)
    with pytest.raises(InputError, match="coordinate_weight"):
        build("densefusion", head="coordinates", coordinate_weight=-1.0)


def test_the_refiner_starts_from_the_fit_and_the_coordinate_head_is_frozen_then():
    model = build("densefusion", **COORDS)
    batch = batch_of(range(2))
    model.train()
    before = forward_batch(model.eval(), batch)
    model.refining.fill_(True)
    model.train()
    assert not model.coordinate_head.training  # frozen with the estimator
    output = forward_batch(model, batch)
    torch.testing.assert_close(output.estimate_rotation, before.rotation, atol=1e-5, rtol=1e-4)
    assert output.refinement is not None
    torch.testing.assert_close(output.rotation, output.refinement.rotation)
    losses = model.loss(output, batch)
    losses.total.backward()
    assert all(p.grad is None for p in model.coordinate_head.parameters())
    assert any(p.grad is not None for p in model.refiner.parameters())


def test_a_hypotheses_model_has_no_coordinate_head_and_its_state_dict_is_unchanged():
    model = build("densefusion")
    assert model.coordinate_head is None
    assert not any(k.startswith("coordinate_head") for k in model.state_dict())
    assert forward_batch(model, batch_of([0])).coordinates is None
    assert isinstance(model, DenseFusionPoseModel)


@pytest.mark.parametrize("variant", VARIANTS)
def test_with_xyz_scale_the_outputs_follow_a_translation_of_the_points(variant):
    """Centred inputs: moving the observed points by v moves every hypothesis by v and changes
    nothing else (the texture crop is the same); in camera-frame metres it changes them,
    unless MMF-GCN, itself centred, has replaced the host's ``feat``."""
    batch = batch_of(range(2))
    shift = torch.tensor([0.05, -0.03, 0.2])
    moved = {**batch, "points": batch["points"] + shift}
    fused = variant in ("densefusion+mmfgcn", "densefusion+both")
    for scale, invariant in ((0.1, True), (None, fused)):
        model = build(variant, xyz_scale=scale).eval()
        with torch.no_grad():
            a, b = forward_batch(model, batch), forward_batch(model, moved)
        same = torch.allclose(a.point_translations + shift, b.point_translations, atol=1e-5)
        same &= torch.allclose(a.point_quaternions, b.point_quaternions, atol=1e-5)
        same &= torch.allclose(a.confidence, b.confidence, atol=1e-5)
        assert same == invariant, (variant, scale)


def test_host_geometry_centres_and_scales_only_when_the_host_asks():
    from types import SimpleNamespace

    from prgcn_modules.adapters.densefusion import host_geometry

    points = torch.tensor([[[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]]])  # (1, 2, 3)
    raw = host_geometry(SimpleNamespace(), points)
    torch.testing.assert_close(raw, points.transpose(1, 2))
    centred = host_geometry(SimpleNamespace(xyz_scale=0.1), points)
    torch.testing.assert_close(centred, torch.tensor([[[-1.0, 1.0], [0.0, 0.0], [0.0, 0.0]]]))


@pytest.mark.parametrize("value", [0.0, -0.1, float("nan"), True, "0.1"])
def test_a_bad_xyz_scale_is_refused_naming_it(value):
    with pytest.raises(InputError, match="xyz_scale"):
        build("densefusion", xyz_scale=value)


@pytest.mark.parametrize("variant", ["densefusion+mmfgcn", "densefusion+both"])
def test_under_the_coordinate_head_mmfgcn_is_read_unprojected(variant):
    fused = build(variant, head="coordinates").net
    assert fused.projection is None
    d = fused.mmfgcn.out_channels
    assert fused.feature_channels == d
    model = build(variant, **COORDS)
    assert model.coordinate_head.in_channels == d + 3
    assert build(variant).net.projection.out_features == 1408  # DenseFusion's heads: projected


@pytest.mark.parametrize("variant", ["densefusion+mmfgcn", "densefusion+both"])
def test_point_colour_gives_mmfgcn_each_chosen_pixels_colour(variant):
    model = build(variant, point_colour=True, **COORDS).eval()
    mmfgcn = model.net.mmfgcn
    assert mmfgcn.rgb_channels == model.net.spec.emb_channels + 3
    seen = {}

    def keep(module, args):
        seen["nodes"] = args[1]

    mmfgcn.register_forward_pre_hook(keep)
    batch = batch_of([0, 1])
    output = forward_batch(model, batch)
    w = batch["rgb_crop"].shape[-1]
    for b in range(2):
        for n in (0, 5, NUM_POINTS - 1):
            pixel = int(batch["choose"][b, n])
            colour = batch["rgb_crop"][b, :, pixel // w, pixel % w] - 0.5
            torch.testing.assert_close(seen["nodes"][b, n, -3:], colour)
    # the colours matter: another colour at the chosen pixels moves the coordinates
    brighter = dict(batch, rgb_crop=(batch["rgb_crop"] * 0.5 + 0.25))
    assert not torch.allclose(forward_batch(model, brighter).coordinates, output.coordinates)
    model.train()
    model.loss(forward_batch(model, batch), batch).total.backward()
    assert all(p.grad is not None for p in mmfgcn.parameters() if p.requires_grad)


def test_point_colour_is_refused_without_mmfgcn_naming_the_variants():
    for variant in ("densefusion", "densefusion+prn"):
        with pytest.raises(InputError, match="point_colour.*'densefusion\\+mmfgcn'"):
            build(variant, point_colour=True, **COORDS)
    with pytest.raises(InputError, match="point_colour must be true or false"):
        build("densefusion+mmfgcn", point_colour="yes", **COORDS)


def test_attach_checks_point_colour_and_project_against_the_host():
    from prgcn_modules.adapters.densefusion import DenseFusionNet, attach

    from prgcn_modules.nn import MMFGCN, PRN

    host = DenseFusionNet(NUM_POINTS, 3)
    with pytest.raises(InputError, match="needs mmfgcn"):
        attach(host, prn=PRN(NUM_POINTS, 16), point_colour=True)
    narrow = MMFGCN(32, k=4, use_refined=False, fc_channels=(16,))
    with pytest.raises(InputError, match=r"\+ 3 \(point_colour.*= 35; got 32"):
        attach(host, mmfgcn=narrow, point_colour=True)
    unprojected = attach(
        host,
        mmfgcn=MMFGCN(35, k=4, use_refined=False, fc_channels=(16,)),
        point_colour=True,
        project=False,
    )
    assert unprojected.projection is None and unprojected.feature_channels == 16
    points = torch.randn(2, NUM_POINTS, 3) * 0.03 + torch.tensor([0.0, 0.0, 0.7])
    emb = torch.randn(2, 32, NUM_POINTS)
    colours = torch.rand(2, NUM_POINTS, 3) - 0.5
    assert unprojected.features(points, emb, None, colours).shape == (2, 16, NUM_POINTS)
    with pytest.raises(InputError, match="needs colours="):
        unprojected.features(points, emb, None)
    img = torch.rand(2, 3, 24, 32)
    choose = torch.randint(0, 24 * 32, (2, NUM_POINTS))
    with pytest.raises(InputError, match="project=True"):
        unprojected(img, points, choose, torch.zeros(2, dtype=torch.long))
