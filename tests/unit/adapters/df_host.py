"""A PoseNet written for the tests from DenseFusion's published layer list (lib/network.py:
``PoseNetFeat`` and ``PoseNet``), not from this package: it is the "foreign host" attach() must
accept. Like the released code it reads batch element 0 only, and its ``cnn`` holds an
``nn.DataParallel`` (so its checkpoint keys contain ``cnn.model.module.``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class StandInPSP(nn.Module):
    """A cheap stand-in for DenseFusion's PSPNet: (B, 3, H, W) → (B, 32, H, W)."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 32, 3, padding=1)

    def forward(self, img):
        return F.relu(self.conv(img))


class StandInResnet(nn.Module):  # DenseFusion's ModifiedResnet: a DataParallel inside
    def __init__(self):
        super().__init__()
        self.model = nn.DataParallel(StandInPSP())

    def forward(self, x):
        return self.model(x)


class PublishedFeat(nn.Module):
    def __init__(self, num_points):
        super().__init__()
        self.conv1 = nn.Conv1d(3, 64, 1)
        self.conv2 = nn.Conv1d(64, 128, 1)
        self.e_conv1 = nn.Conv1d(32, 64, 1)
        self.e_conv2 = nn.Conv1d(64, 128, 1)
        self.conv5 = nn.Conv1d(256, 512, 1)
        self.conv6 = nn.Conv1d(512, 1024, 1)
        self.ap1 = nn.AvgPool1d(num_points)
        self.num_points = num_points

    def forward(self, x, emb):
        geo1 = F.relu(self.conv1(x))
        col1 = F.relu(self.e_conv1(emb))
        geo2 = F.relu(self.conv2(geo1))
        col2 = F.relu(self.e_conv2(col1))
        low = torch.cat((geo1, col1), dim=1)
        mid = torch.cat((geo2, col2), dim=1)
        glob = F.relu(self.conv6(F.relu(self.conv5(mid))))
        glob = self.ap1(glob).view(-1, 1024, 1).repeat(1, 1, self.num_points)
        return torch.cat([low, mid, glob], 1)


class PublishedPoseNet(nn.Module):
    def __init__(self, num_points, num_obj):
        super().__init__()
        self.num_points = num_points
        self.num_obj = num_obj
        self.cnn = StandInResnet()
        self.feat = PublishedFeat(num_points)
        for tag, out in (("r", 4), ("t", 3), ("c", 1)):
            setattr(self, f"conv1_{tag}", nn.Conv1d(1408, 640, 1))
            setattr(self, f"conv2_{tag}", nn.Conv1d(640, 256, 1))
            setattr(self, f"conv3_{tag}", nn.Conv1d(256, 128, 1))
            setattr(self, f"conv4_{tag}", nn.Conv1d(128, num_obj * out, 1))

    def forward(self, img, x, choose, obj):
        """DenseFusion's forward: element 0 of the batch only."""
        out_img = self.cnn(img)
        bs, di = out_img.shape[:2]
        emb = torch.gather(out_img.view(bs, di, -1), 2, choose.repeat(1, di, 1)).contiguous()
        feats = self.feat(x.transpose(2, 1).contiguous(), emb)
        outs = []
        for tag, width in (("r", 4), ("t", 3), ("c", 1)):
            h = feats
            for layer in (1, 2, 3):
                h = F.relu(getattr(self, f"conv{layer}_{tag}")(h))
            h = getattr(self, f"conv4_{tag}")(h)
            if tag == "c":
                h = torch.sigmoid(h)
            h = h.view(bs, self.num_obj, width, self.num_points)
            outs.append(torch.index_select(h[0], 0, obj[0]).transpose(2, 1).contiguous())
        return outs[0], outs[1], outs[2], emb.detach()
