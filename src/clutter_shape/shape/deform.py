"""The paper's box-cage deformation in torch, and uniform sampling of the deformed mesh.

``deform`` is the batched, differentiable twin of
:func:`clutter_shape.objects.deformation.deform_vertices` (which made the simulated
instances): V_d = F_sur(F_sca(V_0)), then re-centred on its bounding box, because the
canonical origin is the box centre (spec section 1) and F_sur can shift it.
"""

from __future__ import annotations

import torch


def deform(vertices: torch.Tensor, scale: torch.Tensor, surface: torch.Tensor) -> torch.Tensor:
    """Deform template vertices by per-item box-cage parameters.

    Parameters
    ----------
    vertices : (V, 3) or (B, V, 3) template vertices, canonical frame.
    scale : (B, 3) alpha_x, alpha_y, alpha_z of F_sca.
    surface : (B,) eps of F_sur.

    Returns
    -------
    (B, V, 3) deformed vertices, bounding box centred on the origin.
    """
    if vertices.dim() == 2:
        vertices = vertices.unsqueeze(0).expand(scale.shape[0], -1, -1)
    scaled = vertices * scale[:, None, :]
    z = scaled[..., 2]
    z_low = z.min(dim=1, keepdim=True).values
    z_high = z.max(dim=1, keepdim=True).values
    t = (z - z_low) / (z_high - z_low).clamp_min(1e-9)
    xy = scaled[..., :2] * (1.0 + surface[:, None] * t).unsqueeze(-1)
    out = torch.cat([xy, z.unsqueeze(-1)], dim=-1)
    centre = 0.5 * (out.min(dim=1).values + out.max(dim=1).values)
    return out - centre[:, None, :]


class SurfaceSampler:
    """Points uniform over the area of a deformed mesh, differentiable in its vertices.

    Barycentric coordinates and the uniform numbers that pick faces are drawn once; each
    call picks faces in proportion to the *deformed* areas (F_sur stretches the top more
    than the bottom), then places the fixed barycentric samples on them. Face choice is
    piecewise constant, so gradients reach alpha and eps through the point positions.
    """

    def __init__(self, faces: torch.Tensor, count: int, seed: int = 0):
        generator = torch.Generator().manual_seed(seed)
        self.faces = faces.long()
        self.count = count
        self.barycentric, self.pick = self.draw(count, generator)

    @staticmethod
    def draw(count: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Fresh (count, 3) barycentric coordinates and (count,) face picks from ``generator``."""
        r1 = torch.rand(count, generator=generator, dtype=torch.float64).sqrt()
        r2 = torch.rand(count, generator=generator, dtype=torch.float64)
        barycentric = torch.stack([1 - r1, r1 * (1 - r2), r1 * r2], dim=1)
        return barycentric, torch.rand(count, generator=generator, dtype=torch.float64)

    def __call__(
        self,
        vertices: torch.Tensor,
        generator: torch.Generator | None = None,
        draw: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """(B, count, 3) samples on the meshes (B, V, 3); ``generator`` draws fresh samples,
        ``draw`` (from ``SurfaceSampler.draw``) places given ones (one draw for several meshes)."""
        barycentric, pick = self.barycentric, self.pick
        if draw is not None:
            barycentric, pick = draw
        elif generator is not None:
            barycentric, pick = self.draw(self.count, generator)
        barycentric = barycentric.to(vertices)
        triangles = vertices[:, self.faces]  # (B, F, 3, 3)
        with torch.no_grad():
            cross = torch.linalg.cross(triangles[:, :, 1] - triangles[:, :, 0], triangles[:, :, 2] - triangles[:, :, 0])
            cdf = torch.cumsum(cross.norm(dim=-1).double(), dim=1)
            cdf = cdf / cdf[:, -1:]
            face = torch.searchsorted(cdf, pick.to(cdf.device).expand(cdf.shape[0], -1).contiguous())
            face = face.clamp_max(self.faces.shape[0] - 1)
        chosen = torch.gather(triangles, 1, face[:, :, None, None].expand(-1, -1, 3, 3))  # (B, count, 3, 3)
        return (chosen * barycentric[None, :, :, None]).sum(dim=2)
