"""The PVN3D-style host: shapes and a training step (plain and + MMF-GCN, B = 1 and B > 1),
batch independence, losses by hand, voting that recovers known poses, the segmenter, attach's
errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from prgcn_modules.adapters.pvn3d import (
    CPU_HEAD_CHANNELS,
    CPU_RADIUS_SCALE,
    FUSION_CHANNELS,
    SA_RADII,
    MMFGCNFusion,
    PointNet2MSG,
    PVN3DLoss,
    PVN3DNet,
    PVN3DOutput,
    PVN3DPoseConfig,
    PVN3DPoseModel,
    PVN3DWithMMFGCN,
    attach,
    estimate_poses,
    focal_loss,
    keypoint_table,
    labels_to_masks,
    masked_offset_l1,
    mean_shift,
    segment_frame,
    vote_pose,
)

from prgcn_modules.data.bop import BopDataset
from prgcn_modules.data.scene import SceneSampleDataset, collate_scenes, object_keypoints
from prgcn_modules.errors import HostIncompatibleError, InputError, ShapeError
from prgcn_modules.nn import MMFGCN, TextureEncoder
from prgcn_modules.ops import quaternion_to_matrix

N = 128
SMALL_MMFGCN = {"k": 8, "geometry_channels": (32, 32), "fc_channels": (64,)}


def _host(num_objects=3, seed=0) -> PVN3DNet:
    torch.manual_seed(seed)
    texture = TextureEncoder(128, up_channels=(), pyramid_channels=16, psp_channels=32)
    return PVN3DNet(num_objects, sa_npoints=(32, 16, 8, 4), texture=texture)


def _inputs(batch: int, seed: int = 1, height=48, width=64):
    generator = torch.Generator().manual_seed(seed)
    rgb = torch.rand(batch, 3, height, width, generator=generator)
    points = torch.rand(batch, N, 3, generator=generator) * 0.3 + torch.tensor([0.0, 0.0, 0.8])
    choose = torch.randint(0, height * width, (batch, N), generator=generator)
    colours = torch.rand(batch, N, 3, generator=generator)
    return rgb, points, choose, colours


def _targets(batch: int, seed: int = 2):
    generator = torch.Generator().manual_seed(seed)
    return {
        "labels": torch.randint(0, 4, (batch, N), generator=generator),
        "keypoint_offsets": torch.randn(batch, N, 8, 3, generator=generator) * 0.05,
        "centre_offsets": torch.randn(batch, N, 3, generator=generator) * 0.05,
    }


@pytest.fixture(autouse=True)
def one_thread():
    """Two threads on the 2 shared cores of the test machine cost these small ops up to 50x
    (thread synchronisation under load); the results do not depend on it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("variant", ["plain", "mmfgcn"])
def test_shapes_and_a_training_step(batch, variant):
    host = _host()
    model = host if variant == "plain" else attach(host, mmfgcn=SMALL_MMFGCN)
    model.train()
    out = model(*_inputs(batch))
    assert isinstance(out, PVN3DOutput)
    assert out.keypoint_offsets.shape == (batch, N, 8, 3)
    assert out.segmentation.shape == (batch, N, 4)
    assert out.centre_offsets.shape == (batch, N, 3)
    losses = PVN3DLoss()(out, _targets(batch))
    assert torch.isfinite(losses.total)
    torch.testing.assert_close(
        losses.total, 2 * losses.segmentation + losses.keypoints + losses.centre
    )
    optimiser = torch.optim.SGD(model.parameters(), lr=1e-3)
    optimiser.zero_grad()
    losses.total.backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None]
    assert missing == []
    before = [p.detach().clone() for p in model.parameters()]
    optimiser.step()
    assert any(not torch.equal(a, p) for a, p in zip(before, model.parameters(), strict=True))


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["plain", "mmfgcn"])
def test_batch_elements_are_independent_in_eval_mode(variant):
    host = _host()
    model = host if variant == "plain" else attach(host, mmfgcn=SMALL_MMFGCN)
    model.eval()
    rgb, points, choose, colours = _inputs(2)
    with torch.no_grad():
        both = model(rgb, points, choose, colours)
        alone = model(rgb[1:], points[1:], choose[1:], colours[1:])
        shuffled = model(rgb[[1, 0]], points[[1, 0]], choose[[1, 0]], colours[[1, 0]])
    for a, b, c in zip(both, alone, shuffled, strict=True):
        torch.testing.assert_close(a[1:], b, atol=2e-5, rtol=1e-4)
        torch.testing.assert_close(a[1:], c[:1], atol=2e-5, rtol=1e-4)


def test_fusion_is_1792_and_pvn3d_choose_layout_accepted():
    host = _host()
    host.eval()
    rgb, points, choose, colours = _inputs(1)
    rgb_emb = host.texture.forward_at(rgb, choose)
    cld_emb = host.pointnet2(points, colours)
    fused = host.fusion(rgb_emb, cld_emb, points)
    assert fused.shape == (1, N, FUSION_CHANNELS)
    torch.testing.assert_close(fused[0, :, :128], rgb_emb[0])  # feat_1 = [rgb, cld] first
    torch.testing.assert_close(fused[0, :, 128:256], cld_emb[0])
    assert torch.allclose(fused[0, :, -1024:], fused[0, :1, -1024:])  # the pooled global code
    with torch.no_grad():
        ours = host(rgb, points, choose, colours)
        theirs = host(rgb, points, choose[:, None, :], colours)  # PVN3D's (B, 1, N)
    torch.testing.assert_close(ours.segmentation, theirs.segmentation)


def test_input_errors():
    host = _host()
    rgb, points, choose, colours = _inputs(1)
    with pytest.raises(InputError, match="points must hold at least 32 points"):
        host(rgb, points[:, :20], choose[:, :20], colours[:, :20])
    with pytest.raises(ShapeError, match=r"point_features must have shape \(1, 128, 3\)"):
        host(rgb, points, choose, colours[..., :2])
    with pytest.raises(ShapeError, match=r"choose must have shape \(1, 128\)"):
        host(rgb, points, choose[:, :10], colours)


# ----------------------------------------------------------------------------- losses


def test_focal_loss_by_hand():
    logits = torch.tensor([[[2.0, 0.0], [0.0, 1.0]]])
    labels = torch.tensor([[0, 0]])
    p = torch.softmax(logits, -1)[0, :, 0]
    expected = (-((1 - p) ** 2) * p.log()).mean()
    torch.testing.assert_close(focal_loss(logits, labels), expected)
    ce = torch.nn.functional.cross_entropy(logits[0], labels[0])
    torch.testing.assert_close(focal_loss(logits, labels, gamma=0.0), ce)


def test_masked_offset_l1_by_hand():
    predicted = torch.zeros(1, 3, 2, 3)
    target = torch.zeros(1, 3, 2, 3)
    target[0, 0, 0] = torch.tensor([1.0, -2.0, 0.5])  # an object point: |.| = 3.5
    target[0, 2] = 100.0  # a background point: ignored
    labels = torch.tensor([[1, 2, 0]])
    # keypoint 0: 3.5 / (2 + 1e-3); keypoint 1: 0; mean over the two keypoints
    expected = torch.tensor((3.5 / 2.001 + 0.0) / 2)
    torch.testing.assert_close(masked_offset_l1(predicted, target, labels), expected)
    centre = masked_offset_l1(predicted[:, :, 0], target[:, :, 0], labels)
    torch.testing.assert_close(centre, torch.tensor(3.5 / 2.001))


# ----------------------------------------------------------------------------- voting


def _synthetic_object(generator, votes=400, outliers=0.0, noise=0.0):
    q = torch.randn(4, generator=generator, dtype=torch.float64)
    R = quaternion_to_matrix((q / q.norm())[None])[0]
    t = torch.tensor([0.05, -0.1, 0.9], dtype=torch.float64)
    model_kp = (torch.rand(8, 3, generator=generator, dtype=torch.float64) - 0.5) * 0.15
    model_ctr = torch.tensor([0.01, 0.0, -0.02], dtype=torch.float64)
    surface = (torch.rand(votes, 3, generator=generator, dtype=torch.float64) - 0.5) * 0.1
    points = surface @ R.T + t
    kp_offsets = (model_kp @ R.T + t)[None] - points[:, None]
    ctr_offsets = (R @ model_ctr + t)[None] - points
    kp_offsets = kp_offsets + noise * torch.randn(kp_offsets.shape, generator=generator).double()
    ctr_offsets = ctr_offsets + noise * torch.randn(ctr_offsets.shape, generator=generator).double()
    bad = int(outliers * votes)
    kp_offsets[:bad] = (torch.rand(bad, 8, 3, generator=generator).double() - 0.5) * 0.6
    ctr_offsets[:bad] = (torch.rand(bad, 3, generator=generator).double() - 0.5) * 0.6
    return points, kp_offsets, ctr_offsets, model_kp, model_ctr, R, t


def _angle_deg(Ra, Rb) -> float:
    cos = ((Ra.T @ Rb).trace() - 1) / 2
    return math.degrees(float(torch.arccos(cos.clamp(-1, 1))))


def test_voting_recovers_a_known_pose_from_noiseless_votes():
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        points, kp, ctr, model_kp, model_ctr, R, t = _synthetic_object(generator)
        R_hat, t_hat, voted = vote_pose(points, kp, ctr, model_kp, model_ctr)
        torch.testing.assert_close(R_hat, R, atol=1e-5, rtol=0)
        torch.testing.assert_close(t_hat, t, atol=1e-5, rtol=0)
        assert torch.linalg.det(R_hat) > 0


def test_voting_with_outliers_stays_within_the_bound():
    """30% of the points vote anywhere in a 60 cm cube, the rest with 2 mm noise: the pose
    stays within 2 mm and 1 degree (measured: under 0.1 mm and 0.1 degree)."""
    generator = torch.Generator().manual_seed(1)
    for _ in range(3):
        points, kp, ctr, model_kp, model_ctr, R, t = _synthetic_object(
            generator, outliers=0.3, noise=0.002
        )
        R_hat, t_hat, _ = vote_pose(points, kp, ctr, model_kp, model_ctr)
        assert float((t_hat - t).norm()) < 0.002
        assert _angle_deg(R_hat, R) < 1.0


def test_mean_shift_finds_the_larger_cluster_and_chunks_agree():
    generator = torch.Generator().manual_seed(2)
    big = torch.tensor([0.3, 0.0, 1.0]) + 0.005 * torch.randn(60, 3, generator=generator)
    small = torch.tensor([-0.3, 0.1, 1.0]) + 0.005 * torch.randn(25, 3, generator=generator)
    votes = torch.cat([small, big]).double()
    mode, inliers = mean_shift(votes)
    assert float((mode - votes[25:].mean(0)).norm()) < 1e-3
    assert inliers[25:].all() and not inliers[:25].any()
    chunked, _ = mean_shift(votes, chunk=7)
    torch.testing.assert_close(chunked, mode)
    strided, _ = mean_shift(votes, max_seeds=10)
    assert float((strided - mode).norm()) < 1e-3
    with pytest.raises(InputError, match="at least one vote"):
        mean_shift(torch.zeros(0, 3))


# ----------------------------------------------------------------------------- scene data


@pytest.fixture(scope="module")
def scene(tiny_scene_dataset, tmp_path_factory):
    import shutil

    root = tmp_path_factory.mktemp("pvn3d-scene") / "tiny"
    shutil.copytree(tiny_scene_dataset, root)
    bop = BopDataset(root, "train")
    keypoints = object_keypoints(bop)
    return bop, keypoints


def test_estimate_poses_from_perfect_outputs_recovers_the_ground_truth(scene):
    bop, keypoints = scene
    dataset = SceneSampleDataset(bop, n_scene=2048, keypoints=keypoints)
    batch = collate_scenes([dataset[0], dataset[1]])
    O = len(bop.obj_ids)
    segmentation = torch.nn.functional.one_hot(batch["labels"], O + 1).float()
    output = PVN3DOutput(batch["keypoint_offsets"], segmentation, batch["centre_offsets"])
    model_kp, model_ctr = keypoint_table(keypoints, bop.obj_ids)
    poses = estimate_poses(output, batch["points"], model_kp, model_ctr, min_points=5)
    checked = 0
    for b in range(2):
        for i in range(int(batch["num_instances"][b])):
            cls = int(batch["obj_index"][b, i])
            if int((batch["labels"][b] == cls + 1).sum()) < 5:
                assert not poses.found[b, cls]
                continue
            assert poses.found[b, cls]
            torch.testing.assert_close(
                poses.rotation[b, cls], batch["rotation"][b, i], atol=1e-4, rtol=0
            )
            torch.testing.assert_close(
                poses.translation[b, cls], batch["translation"][b, i], atol=1e-5, rtol=0
            )
            checked += 1
    assert checked >= 3
    absent = [c for c in range(O) if c not in batch["obj_index"][0].tolist()]
    assert not poses.found[0, absent].any()


def test_segmenter_masks_from_perfect_labels_reproduce_the_gt_masks(scene):
    bop, keypoints = scene
    frame = bop.frames[0]
    depth = bop.load_depth(frame)
    valid = depth > 0
    dataset = SceneSampleDataset(bop, n_scene=int(valid.sum()), keypoints=keypoints)
    sample = dataset[0]
    masks = labels_to_masks(
        torch.from_numpy(sample.labels), torch.from_numpy(sample.choose), depth.shape,
        num_objects=len(bop.obj_ids),
    )  # fmt: skip
    assert masks.shape == (len(bop.obj_ids), *depth.shape) and masks.dtype == torch.bool
    gt = bop.load_masks(frame)
    for inst, mask in zip(frame.instances, gt, strict=True):
        expected = torch.from_numpy(mask & valid)
        assert torch.equal(masks[bop.obj_index(inst.obj_id)], expected)
    present = {bop.obj_index(i.obj_id) for i in frame.instances}
    assert all(not masks[c].any() for c in range(len(bop.obj_ids)) if c not in present)
    # a subsample with nearest fill comes close to the full masks
    sparse = SceneSampleDataset(bop, n_scene=4000, keypoints=keypoints)[0]
    filled = labels_to_masks(
        torch.from_numpy(sparse.labels), torch.from_numpy(sparse.choose), depth.shape,
        num_objects=len(bop.obj_ids), valid=torch.from_numpy(valid), fill="nearest",
    )  # fmt: skip
    for inst, mask in zip(frame.instances, gt, strict=True):
        expected = torch.from_numpy(mask & valid)
        got = filled[bop.obj_index(inst.obj_id)]
        iou = (got & expected).sum() / (got | expected).sum()
        assert iou > 0.7
    with pytest.raises(InputError, match='fill="nearest" needs valid='):
        labels_to_masks(torch.zeros(3), torch.zeros(3), (4, 4), num_objects=1, fill="nearest")


def test_segment_frame_gives_one_class_per_pixel(scene):
    bop, _ = scene
    frame = bop.frames[0]
    host = _host(num_objects=len(bop.obj_ids))
    masks = segment_frame(host, bop.load_rgb(frame), bop.load_depth(frame), frame.K, n_scene=256)
    assert masks.shape == (len(bop.obj_ids), 120, 160) and masks.dtype == torch.bool
    assert masks.sum(0).le(1).all()
    assert not masks[:, torch.from_numpy(bop.load_depth(frame) == 0)].any()
    assert host.training  # the mode is restored


# ----------------------------------------------------------------------------- attach


def test_attach_builds_mmfgcn_in_the_fusion_slot():
    host = _host()
    wrapped = attach(host, mmfgcn=True)
    assert isinstance(wrapped, PVN3DWithMMFGCN) and isinstance(wrapped.fusion, MMFGCNFusion)
    assert wrapped.fusion.mmfgcn.rgb_channels == 256 and not wrapped.fusion.mmfgcn.use_refined
    assert wrapped.pointnet2 is host.pointnet2 and wrapped.seg_head is host.seg_head
    assert not any(p is q for p in wrapped.parameters() for q in host.fusion.parameters())
    ids = {id(p) for p in wrapped.adapter_parameters}
    assert ids == {id(p) for p in wrapped.fusion.parameters()}
    given = MMFGCN(256, use_refined=False, fc_channels=(FUSION_CHANNELS,), k=8)
    assert isinstance(attach(host, mmfgcn=given).fusion.project, torch.nn.Identity)


def test_attach_errors_say_why():
    host = _host()
    with pytest.raises(HostIncompatibleError, match="PVN3D never crops an object"):
        attach(host, prn=object())
    with pytest.raises(HostIncompatibleError, match="use_refined=True"):
        attach(host, mmfgcn=MMFGCN(256, k=8, num_refined_samples=16))
    with pytest.raises(HostIncompatibleError, match=r"rgb_channels must be 256.*got 32"):
        attach(host, mmfgcn=MMFGCN(32, use_refined=False))
    partial = torch.nn.Module()
    partial.texture = host.texture  # a host that stops after its RGB branch
    with pytest.raises(HostIncompatibleError, match="host has no attribute 'pointnet2'"):
        attach(partial, mmfgcn=True)
    with pytest.raises(InputError, match="attach needs mmfgcn="):
        attach(host)


def test_cpu_host_uses_the_cpu_levels():
    host = PVN3DNet.cpu(2, texture=TextureEncoder(128, up_channels=(), psp_channels=32))
    assert host.pointnet2.npoints == (512, 256, 128, 32)
    assert np.array(host.pointnet2.npoints).tolist() == [m.npoint for m in host.pointnet2.sa]


def test_cpu_host_scales_the_radii_and_narrows_the_heads():
    texture = TextureEncoder(128, up_channels=(), psp_channels=32)
    host = PVN3DNet.cpu(3, texture=texture)
    assert host.radius_scale == CPU_RADIUS_SCALE == 2.5
    first = host.pointnet2.sa[0].radii
    assert first == pytest.approx((0.0175 * 2.5, 0.025 * 2.5))
    for level, module in enumerate(host.pointnet2.sa):
        assert module.radii == pytest.approx(tuple(r * 2.5 for r in SA_RADII[level]))
    widths = [m.out_channels for m in host.seg_head if isinstance(m, torch.nn.Conv1d)]
    assert widths == [*CPU_HEAD_CHANNELS, 128, 4]  # 3 objects + background
    widths = [m.out_channels for m in host.keypoint_head if isinstance(m, torch.nn.Conv1d)]
    assert widths == [256, 128, 128, 3 * 8]  # the 256 narrows to the hidden width 128
    full = PVN3DNet(3, texture=TextureEncoder(128, up_channels=(), psp_channels=32))
    assert full.pointnet2.sa[0].radii == SA_RADII[0]  # PVN3D's own by default
    widths = [m.out_channels for m in full.keypoint_head if isinstance(m, torch.nn.Conv1d)]
    assert widths == [1024, 512, 256, 24]
    with pytest.raises(InputError, match="radius_scale"):
        PVN3DNet(3, radius_scale=0.0, texture=texture)
    with pytest.raises(InputError, match="head_channels"):
        PVN3DNet(3, head_channels=(256,), texture=texture)


def test_balanced_focal_loss_by_hand():
    # 4 points: 3 background, 1 object. shares 3/4 and 1/4 -> weights 1/sqrt(.75), 1/sqrt(.25),
    # normalised to average 1 over the points.
    logits = torch.tensor([[[1.0, 0.0], [0.5, 0.0], [2.0, 0.0], [0.0, 0.3]]])
    labels = torch.tensor([[0, 0, 0, 1]])
    p_t = torch.softmax(logits, -1)[0].gather(-1, labels[0, :, None])[:, 0]
    raw = torch.tensor([1 / math.sqrt(0.75)] * 3 + [1 / math.sqrt(0.25)])
    weights = raw / raw.mean()
    expected = (-weights * (1 - p_t) ** 2 * p_t.log()).mean()
    torch.testing.assert_close(focal_loss(logits, labels, class_weighting="balanced"), expected)
    # one class only: every weight is 1, the plain loss
    same = torch.zeros(1, 4, dtype=torch.int64)
    torch.testing.assert_close(
        focal_loss(logits, same, class_weighting="balanced"), focal_loss(logits, same)
    )
    # a rare class's point counts more than under "none"
    plain = PVN3DLoss()
    balanced = PVN3DLoss(class_weighting="balanced")
    assert balanced.class_weighting == "balanced" and plain.class_weighting == "none"
    with pytest.raises(InputError, match="class_weighting"):
        focal_loss(logits, labels, class_weighting="inverse")


def test_colour_skip_feeds_each_points_colour_to_the_heads():
    torch.manual_seed(0)
    texture = TextureEncoder(128, up_channels=(), psp_channels=32)
    host = PVN3DNet(2, sa_npoints=(64, 32, 16, 8), colour_skip=True, texture=texture).eval()
    plain = PVN3DNet(2, sa_npoints=(64, 32, 16, 8), texture=texture)
    assert not plain.colour_skip  # PVN3D's own network reads the fused features only
    assert host.seg_head[0].in_channels == FUSION_CHANNELS + 3
    assert plain.seg_head[0].in_channels == FUSION_CHANNELS
    g = torch.Generator().manual_seed(1)
    rgb = torch.rand(1, 3, 24, 32, generator=g)
    points = torch.randn(1, 96, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    choose = torch.randperm(24 * 32, generator=g)[:96][None]
    colours = torch.rand(1, 96, 3, generator=g)
    out = host(rgb, points, choose, colours)
    # the heads' first layer sees [fused, colour]: zeroing its colour columns removes the skip
    with torch.no_grad():
        for head in (host.seg_head, host.keypoint_head, host.centre_head):
            head[0].weight[:, FUSION_CHANNELS:] = 0
    shifted = host(rgb, points, choose, colours)
    assert not torch.allclose(out.segmentation, shifted.segmentation)
    host = PVN3DNet(2, sa_npoints=(64, 32, 16, 8), colour_skip=True, texture=texture)
    attached = attach(host, mmfgcn={"k": 8}).eval()
    assert attached.colour_skip
    assert attached(rgb, points, choose, colours).segmentation.shape == (1, 96, 3)


def test_zero_offset_init_starts_every_vote_at_its_point():
    torch.manual_seed(0)
    texture = TextureEncoder(128, up_channels=(), pyramid_channels=16, psp_channels=32)
    zeroed = PVN3DNet(3, sa_npoints=(32, 16, 8, 4), zero_offset_init=True, texture=texture)
    plain = PVN3DNet(3, sa_npoints=(32, 16, 8, 4), texture=texture)
    assert not plain.zero_offset_init  # PVN3D's own network keeps PyTorch's default init
    out = zeroed(*_inputs(2))
    assert out.keypoint_offsets.eq(0).all() and out.centre_offsets.eq(0).all()
    assert not out.segmentation.eq(0).all()  # only the vote heads start at zero
    first = plain(*_inputs(2))
    assert first.keypoint_offsets.abs().mean() > 0.1  # default init: votes far from the points
    # a zero last layer still learns: its weights get a gradient from the offset loss
    loss = masked_offset_l1(out.keypoint_offsets, _targets(2)["keypoint_offsets"],
                            _targets(2)["labels"])  # fmt: skip
    loss.backward()
    assert zeroed.keypoint_head[-1].weight.grad.abs().sum() > 0
    assert PVN3DPoseConfig(num_objects=3).zero_offset_init  # the engine's CPU default


@pytest.mark.parametrize("colour_skip", [False, True])
def test_heads_read_the_pooled_code_once_per_frame_with_the_same_result(colour_skip):
    """The heads take the DenseFusion block's pooled 1024 once per frame: the same outputs as
    the heads run on the whole 1792 (+ colours) repeated at every point, and the same
    gradients."""
    torch.manual_seed(0)
    texture = TextureEncoder(128, up_channels=(), pyramid_channels=16, psp_channels=32)
    host = PVN3DNet(3, sa_npoints=(32, 16, 8, 4), colour_skip=colour_skip, texture=texture)
    host.eval()  # the RGB branch's dropout would differ between the two passes
    rgb, points, choose, colours = _inputs(2)
    out = host(rgb, points, choose, colours)
    rgb_emb = host.texture.forward_at(rgb, choose)
    fused = host.fusion(rgb_emb, host.pointnet2(points, colours), points).transpose(1, 2)
    if colour_skip:
        fused = torch.cat([fused, colours.transpose(1, 2)], dim=1)
    torch.testing.assert_close(out.segmentation, host.seg_head(fused).transpose(1, 2))
    torch.testing.assert_close(out.centre_offsets, host.centre_head(fused).transpose(1, 2))
    kp = host.keypoint_head(fused).view(2, 8, 3, N).permute(0, 3, 1, 2)
    torch.testing.assert_close(out.keypoint_offsets, kp)
    first = host.seg_head[0].weight
    grad = torch.autograd.grad(out.segmentation.square().sum(), first)[0]
    expected = torch.autograd.grad(host.seg_head(fused).square().sum(), first)[0]
    torch.testing.assert_close(grad, expected, atol=1e-5, rtol=1e-4)


def test_point_unit_is_the_length_pointnet2_sees_its_coordinates_in():
    """PointNet++ with ``unit`` u on points in metres computes what PointNet++ in metres
    computes on the points divided by u (balls scaled alike): its MLPs see ``xyz − centre``
    in units of u."""
    torch.manual_seed(0)
    radii = [(0.05, 0.1)] * 4
    small = dict(npoints=(32, 16, 8, 4), nsamples=[(8, 8)] * 4)
    metres = PointNet2MSG(3, radii=radii, **small)
    tenths = PointNet2MSG(3, radii=radii, unit=0.1, **small)
    tenths.load_state_dict(metres.state_dict() | {"unit": torch.tensor(0.1)})
    metres.eval(), tenths.eval()
    points = torch.rand(2, 64, 3) * 0.3
    colours = torch.rand(2, 64, 3)
    scaled = PointNet2MSG(3, radii=[(0.5, 1.0)] * 4, **small).eval()
    scaled.load_state_dict(metres.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(tenths(points, colours), scaled(points / 0.1, colours))
        assert not torch.allclose(tenths(points, colours), metres(points, colours))
    assert float(PointNet2MSG(3).unit) == 1.0  # PVN3D's metres by default
    # a state dict saved before the unit existed: those layers saw metres
    old = {k: v for k, v in tenths.state_dict().items() if k != "unit"}
    tenths.load_state_dict(old)
    assert float(tenths.unit) == 1.0
    with pytest.raises(InputError, match="unit must be a positive length"):
        PointNet2MSG(3, unit=0.0)


@pytest.mark.parametrize("variant", ["plain", "mmfgcn"])
def test_offset_unit_is_the_length_the_vote_heads_predict_in(variant):
    torch.manual_seed(0)
    texture = TextureEncoder(128, up_channels=(), pyramid_channels=16, psp_channels=32)
    metres = PVN3DNet(3, sa_npoints=(32, 16, 8, 4), texture=texture)
    tenths = PVN3DNet(3, sa_npoints=(32, 16, 8, 4), offset_unit=0.1, texture=texture)
    tenths.load_state_dict(metres.state_dict() | {"offset_unit": torch.tensor(0.1)})
    assert float(metres.offset_unit) == 1.0  # PVN3D's metres by default
    if variant == "mmfgcn":
        torch.manual_seed(1)
        metres = attach(metres, mmfgcn=SMALL_MMFGCN)
        torch.manual_seed(1)
        tenths = attach(tenths, mmfgcn=SMALL_MMFGCN)
        assert float(tenths.offset_unit) == pytest.approx(0.1)
    metres.eval(), tenths.eval()
    inputs = _inputs(2)
    with torch.no_grad():
        a, b = metres(*inputs), tenths(*inputs)
    torch.testing.assert_close(b.keypoint_offsets, 0.1 * a.keypoint_offsets)
    torch.testing.assert_close(b.centre_offsets, 0.1 * a.centre_offsets)
    torch.testing.assert_close(b.segmentation, a.segmentation)  # labels are not lengths
    # a state dict saved before the unit existed: those heads predicted metres
    old = {k: v for k, v in tenths.state_dict().items() if not k.endswith("offset_unit")}
    tenths.load_state_dict(old)
    assert float(tenths.offset_unit) == 1.0
    with pytest.raises(InputError, match="offset_unit must be a positive length"):
        PVN3DNet(3, offset_unit=-1.0, texture=texture)


def test_the_cpu_host_sees_pointnet2_coordinates_in_tenths_of_a_metre():
    texture = TextureEncoder(128, up_channels=(), psp_channels=32)
    assert float(PVN3DNet.cpu(3, texture=texture).pointnet2.unit) == pytest.approx(0.1)
    assert float(PVN3DNet(3, texture=texture).pointnet2.unit) == 1.0  # PVN3D's own: metres
    assert PVN3DPoseConfig(num_objects=3).point_unit == pytest.approx(0.1)  # the engine's
    assert PVN3DPoseConfig(num_objects=3).offset_unit == 1.0
    # an engine checkpoint saved before the units existed loads as it was trained: in metres
    model = PVN3DPoseModel(
        3,
        sa_npoints=(32, 16, 8, 4),
        texture_pyramid_channels=16,
        texture_psp_channels=32,
        texture_up_channels=(),
    )
    old = {k: v for k, v in model.state_dict().items() if not k.endswith("unit")}
    model.load_state_dict(old)
    assert float(model.net.pointnet2.unit) == 1.0 and float(model.net.offset_unit) == 1.0
