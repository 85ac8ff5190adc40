"""PoseHead and select_best: shapes, per-class selection, unit quaternions, anchors, argmax."""

from __future__ import annotations

import pytest
import torch

from prgcn_modules.errors import DTypeError, InputError, ShapeError
from prgcn_modules.nn.heads import CoordinateHead, PoseHead, PoseHeadOutput, select_best
from prgcn_modules.ops import quaternion_to_matrix


def _inputs(batch=3, count=100, channels=16, num_objects=13, seed=0):
    gen = torch.Generator().manual_seed(seed)
    features = torch.randn(batch, count, channels, generator=gen)
    points = torch.randn(batch, count, 3, generator=gen) * 0.05 + torch.tensor([0.0, 0.0, 0.8])
    obj_index = torch.randint(0, num_objects, (batch,), generator=gen)
    return features, points, obj_index


def _all_classes_naive(head, features, points, obj_index) -> PoseHeadOutput:
    """DenseFusion's way: every class's outputs, then pick the element's class slice."""
    outs = []
    for branch, width in (
        (head.rotation_head, 4),
        (head.translation_head, 3),
        (head.confidence_head, 1),
    ):
        full = branch.last(branch.mlp(features))  # (B, N, O·width)
        B, N, _ = full.shape
        full = full.view(B, N, head.num_objects, width)
        outs.append(torch.stack([full[b, :, int(obj_index[b])] for b in range(B)]))
    q, t, c = outs
    q = q / q.norm(dim=-1, keepdim=True)
    if head.translation == "offset":
        t = t + points
    return PoseHeadOutput(q, t, torch.sigmoid(c.squeeze(-1)))


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("translation", ["offset", "absolute"])
def test_shapes_and_value_against_all_classes_naive(batch, translation):
    torch.manual_seed(0)
    head = PoseHead(16, 13, translation=translation)
    features, points, obj_index = _inputs(batch=batch)
    out = head(features, points, obj_index)
    assert isinstance(out, PoseHeadOutput)
    assert out.quaternions.shape == (batch, 100, 4)
    assert out.translations.shape == (batch, 100, 3)
    assert out.confidence.shape == (batch, 100)
    naive = _all_classes_naive(head, features, points, obj_index)
    for got, want in zip(out, naive, strict=True):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_quaternions_are_unit_and_confidence_in_open_interval():
    head = PoseHead(16, 5)
    features, points, obj_index = _inputs(num_objects=5)
    out = head(features * 50, points, obj_index)
    torch.testing.assert_close(out.quaternions.norm(dim=-1), torch.ones(3, 100))
    assert ((out.confidence > 0) & (out.confidence < 1)).all()


def test_translation_is_an_offset_from_the_point_by_default():
    head = PoseHead(16, 2)
    with torch.no_grad():
        head.translation_head.last.weight.zero_()
        head.translation_head.last.bias.copy_(torch.tensor([0.01, 0.02, 0.03, 1.0, 2.0, 3.0]))
    features, points, _ = _inputs(num_objects=2)
    obj_index = torch.tensor([0, 1, 1])
    out = head(features, points, obj_index)
    expected = (
        points + torch.tensor([[0.01, 0.02, 0.03], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])[:, None]
    )
    torch.testing.assert_close(out.translations, expected)
    absolute = PoseHead(16, 2, translation="absolute")
    absolute.load_state_dict(head.state_dict())
    torch.testing.assert_close(
        absolute(features, points, obj_index).translations, expected - points
    )


def test_each_element_uses_only_its_own_class():
    head = PoseHead(16, 4)
    features, points, _ = _inputs(num_objects=4)
    obj_index = torch.tensor([0, 2, 3])
    before = head(features, points, obj_index)
    with torch.no_grad():  # perturb class 1, which no element uses
        for branch, width in (
            (head.rotation_head, 4),
            (head.translation_head, 3),
            (head.confidence_head, 1),
        ):
            branch.last.weight[width : 2 * width] += 5.0
    after = head(features, points, obj_index)
    for got, want in zip(after, before, strict=True):
        torch.testing.assert_close(got, want)


def test_permutation_equivariance_and_padding():
    head = PoseHead(16, 3)
    features, points, obj_index = _inputs(num_objects=3, count=20)
    out = head(features, points, obj_index)
    perm = torch.randperm(20)
    out_perm = head(features[:, perm], points[:, perm], obj_index)
    for got, want in zip(out_perm, out, strict=True):
        torch.testing.assert_close(got, want[:, perm])
    padded_f = torch.cat([features, torch.full((3, 5, 16), float("nan"))], dim=1)
    padded_p = torch.cat([points, torch.full((3, 5, 3), float("nan"))], dim=1)
    padded = head(padded_f, padded_p, obj_index, lengths=torch.full((3,), 20))
    for got, want in zip(padded, out, strict=True):
        torch.testing.assert_close(got[:, :20], want)
    assert (padded.confidence[:, 20:] == 0).all()


def test_select_best_picks_the_argmax():
    gen = torch.Generator().manual_seed(1)
    q = torch.randn(3, 10, 4, generator=gen)
    q = q / q.norm(dim=-1, keepdim=True)
    t = torch.randn(3, 10, 3, generator=gen)
    c = torch.rand(3, 10, generator=gen)
    c[0, 7] = 2.0
    c[1, 2] = 2.0
    c[2, 9] = 2.0  # padded below: must not be picked
    lengths = torch.tensor([10, 10, 9])
    best = select_best(q, t, c, lengths)
    want_index = torch.tensor([7, 2, int(c[2, :9].argmax())])
    torch.testing.assert_close(best.index, want_index)
    rows = torch.arange(3)
    torch.testing.assert_close(best.translation, t[rows, want_index])
    torch.testing.assert_close(best.rotation, quaternion_to_matrix(q[rows, want_index]))
    assert best.rotation.shape == (3, 3, 3)
    torch.testing.assert_close(PoseHead.select_best(q, t, c).index, c.argmax(dim=1))
    ties = select_best(q, t, torch.ones(3, 10))
    assert (ties.index == 0).all()  # ties: the lowest index


def test_gradients_and_float64():
    head = PoseHead(16, 3).double()
    features, points, obj_index = _inputs(num_objects=3)
    out = head(features.double(), points.double(), obj_index)
    assert all(t.dtype == torch.float64 for t in out)
    (out.quaternions.sum() + out.translations.sum() + out.confidence.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())


def test_gradcheck_float64_tiny():
    head = PoseHead(4, 2, hidden_channels=(5, 4, 3)).double()
    features = torch.randn(1, 3, 4, dtype=torch.float64, requires_grad=True)
    points = torch.randn(1, 3, 3, dtype=torch.float64, requires_grad=True)
    obj_index = torch.tensor([1])
    assert torch.autograd.gradcheck(lambda f, p: tuple(head(f, p, obj_index)), (features, points))


def test_repr_and_reset():
    head = PoseHead(16, 3)
    assert repr(head) == (
        "PoseHead(16, num_objects=3, hidden_channels=(640, 256, 128), translation='offset')"
    )
    with torch.no_grad():
        head.confidence_head.last.weight.zero_()
    head.reset_parameters()
    assert head.confidence_head.last.weight.abs().sum() > 0


def test_bad_input():
    head = PoseHead(16, 3)
    features, points, obj_index = _inputs(num_objects=3)
    with pytest.raises(InputError, match=r"obj_index must lie in \[0, 3\)"):
        head(features, points, torch.tensor([0, 1, 3]))
    with pytest.raises(ShapeError, match=r"obj_index must have shape \(3,\); got \(3, 1\): flat"):
        head(features, points, obj_index[:, None])
    with pytest.raises(DTypeError, match="obj_index must be an integer tensor"):
        head(features, points, obj_index.float())
    with pytest.raises(ShapeError, match=r"features must have shape \(3, 100, 16\); got"):
        head(features[..., :8], points, obj_index)
    with pytest.raises(ShapeError, match=r"features must have shape \(3, 100, C\)"):
        head(features[:, :50], points, obj_index)
    with pytest.raises(ShapeError, match="looks channels-first"):
        head(features, points.transpose(1, 2), obj_index)
    with pytest.raises(InputError, match="translation must be one of"):
        PoseHead(16, 3, translation="relative")
    with pytest.raises(InputError, match="num_objects must be >= 1"):
        PoseHead(16, 0)
    q, t, c = torch.randn(2, 5, 4), torch.randn(2, 5, 3), torch.rand(2, 5)
    with pytest.raises(ShapeError, match=r"quaternions must have shape \(B, N, 4\)"):
        select_best(q[..., :3], t, c)
    with pytest.raises(ShapeError, match=r"confidence must have shape \(2, 5\)"):
        select_best(q, t, c[:, :4])
    with pytest.raises(InputError, match="lengths must be >= 1 for select_best"):
        select_best(q, t, c, torch.tensor([5, 0]))


# ------------------------------------------------------------------ CoordinateHead


def _posed_cloud(batch=3, count=50, seed=0):
    gen = torch.Generator().manual_seed(seed)
    q = torch.randn(batch, 4, generator=gen)
    rotation = quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))
    translation = torch.tensor([0.0, 0.0, 0.7]) + 0.05 * torch.randn(batch, 3, generator=gen)
    local = (torch.rand(batch, count, 3, generator=gen) - 0.5) * torch.tensor([0.1, 0.06, 0.04])
    points = local @ rotation.transpose(1, 2) + translation[:, None]
    return local, points, rotation, translation


class _Fixed(torch.nn.Module):
    """Stands in for a branch: returns fixed per-point values (divided by the head's scale)."""

    def __init__(self, values):
        super().__init__()
        self.values = values

    def forward(self, features, obj_index):
        return self.values


def test_coordinate_head_fits_the_pose_of_exact_coordinates():
    local, points, rotation, translation = _posed_cloud()
    head = CoordinateHead(8, 2, translation="fit")
    head.coordinate_head = _Fixed(local / head.scale)
    out = head(torch.randn(3, 50, 8), points, torch.tensor([0, 1, 0]))
    torch.testing.assert_close(out.coordinates, local)
    torch.testing.assert_close(out.rotation, rotation, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.translation, translation, atol=1e-5, rtol=0)
    assert out.votes is None and head.translation_head is None
    assert out.confidence.shape == (3, 50) and bool((out.confidence > 0).all())


def test_coordinate_head_translation_is_the_weighted_mean_of_the_votes():
    local, points, rotation, translation = _posed_cloud()
    head = CoordinateHead(8, 2)  # translation="offset", the default
    head.coordinate_head = _Fixed(local / head.scale)
    wrong = torch.zeros(3, 50, 3)
    wrong[:, :10] = 0.2  # ten points vote 20 cm off on each axis...
    offsets = translation[:, None] - points + wrong
    head.translation_head = _Fixed(offsets / head.scale)
    confidence = torch.full((3, 50, 1), 4.0)
    confidence[:, :10] = -30.0  # ...with no confidence
    head.confidence_head = _Fixed(confidence)
    out = head(torch.randn(3, 50, 8), points, torch.tensor([0, 1, 0]))
    torch.testing.assert_close(out.votes, points + offsets)
    torch.testing.assert_close(out.rotation, rotation, atol=1e-5, rtol=0)  # still the fit's
    torch.testing.assert_close(out.translation, translation, atol=1e-5, rtol=0)
    # a naive twin: the confidence-weighted average, one element at a time
    for b in range(3):
        w = out.confidence[b] + 1e-6
        naive = (w[:, None] * out.votes[b]).sum(0) / w.sum()
        torch.testing.assert_close(out.translation[b], naive, atol=1e-6, rtol=0)


def test_coordinate_head_padded_points_never_weigh():
    local, points, rotation, translation = _posed_cloud()
    garbage = local.clone()
    garbage[:, 40:] = 5.0  # wrong coordinates (and votes) on the padded rows only
    lengths = torch.tensor([40, 40, 40])
    for mode in ("fit", "offset"):
        head = CoordinateHead(8, 2, translation=mode)
        head.coordinate_head = _Fixed(garbage / head.scale)
        if mode == "offset":
            offsets = translation[:, None] - points
            offsets[:, 40:] = 5.0
            head.translation_head = _Fixed(offsets / head.scale)
        out = head(torch.randn(3, 50, 8), points, torch.tensor([0, 1, 0]), lengths=lengths)
        assert bool((out.confidence[:, 40:] == 0).all())
        torch.testing.assert_close(out.rotation, rotation, atol=1e-5, rtol=0)
        torch.testing.assert_close(out.translation, translation, atol=1e-5, rtol=0)


def test_coordinate_head_every_parameter_gets_a_gradient_and_follows_float64():
    _, points, _, _ = _posed_cloud()
    torch.manual_seed(0)
    head = CoordinateHead(8, 2, hidden_channels=(16, 8)).double()
    out = head(torch.randn(3, 50, 8, dtype=torch.float64), points.double(), torch.tensor([0, 1, 1]))
    assert out.rotation.dtype == torch.float64
    (out.rotation.sum() + out.translation.sum() + out.coordinates.sum()).backward()
    assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in head.parameters())


def test_coordinate_head_bad_input():
    with pytest.raises(InputError, match="scale must be a positive length"):
        CoordinateHead(8, 2, scale=0)
    with pytest.raises(InputError, match="translation"):
        CoordinateHead(8, 2, translation="absolute")
    head = CoordinateHead(8, 2)
    with pytest.raises(InputError, match="obj_index must lie in"):
        head(torch.randn(1, 10, 8), torch.randn(1, 10, 3), torch.tensor([2]))
