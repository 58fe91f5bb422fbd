"""Colour and metric depth of the xArm scene from one render pass.

MuJoCo's `Renderer` gives depth from a second pass (flat-shaded, segment colours), so an observation
with depth drew the scene twice. The lit pass writes the same depth buffer: read both buffers of
that one pass. Measured on a 2-core AVX2 CPU (software OpenGL), 224 px: colour alone 32 ms, colour
then depth 54 ms, both from one pass 35 ms (RESULTS.md, thirty-seventh session). The colour is the
Renderer's exactly, and so is the depth wherever it is nearer than the env's far clip (the lit pass
puts the skybox at ~150 m, the segment pass at the far plane: both are clipped to `depth_far`);
tests/test_env.py compares the two over an expert episode.
"""

from __future__ import annotations

import mujoco
import numpy as np


class RgbdRenderer(mujoco.Renderer):
    """mujoco.Renderer plus `render_rgbd`: (H, W, 3) uint8 colour and (H, W) float32 z-depth (m)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # The depth buffer as `_metric_depth` reads it: reversed z (1 at the near plane, 0 at the far one),
        # as the Renderer sets it too; set here once so the conversion never depends on its default.
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def render_rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        if self._gl_context:
            self._gl_context.make_current()
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        z = np.empty((self.height, self.width), np.float32)
        mujoco.mjr_render(self._rect, self.scene, self._mjr_context)
        mujoco.mjr_readPixels(rgb, z, self._rect, self._mjr_context)
        if self._gl_context:  # offscreen GL reads bottom row first
            rgb, z = np.flipud(rgb), np.flipud(z)
        return np.ascontiguousarray(rgb), self._metric_depth(z)

    def _metric_depth(self, z: np.ndarray) -> np.ndarray:
        """Reversed-z buffer -> distance along the view axis, with the Renderer's arithmetic (the
        perspective matrix's terms in float32, the division in float64), so both give equal depths."""
        if self.scene.camera[0].orthographic:
            raise ValueError("RgbdRenderer handles perspective cameras only (the xArm scene has no other)")
        extent = self.model.stat.extent
        near, far = np.float32(self.model.vis.map.znear * extent), np.float32(self.model.vis.map.zfar * extent)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        c, d = np.float32(-0.5) * c - np.float32(0.5), np.float32(-0.5) * d
        return (d / (z.astype(np.float64) + c)).astype(np.float32)
