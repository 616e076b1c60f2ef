"""Anchor refinement of KLT and ORB tracks (``track_anchor_px``, off by default: OpenVINS tracks
frame to frame).

Frame-to-frame KLT adds a small error at every step (patch deformation between frames) that
accumulates along a track like a random walk (docs/renderer.md: ~0.15 px per step at 10 Hz, 0.5
px after 10 frames) and that the MSCKF takes as white noise. :class:`AnchorRefiner` keeps, per
camera and track, the patch of the frame the track was first seen in (its anchor template) and
aligns it to each new image with an affine-photometric Lucas-Kanade started at the KLT result
(:func:`.anchor_kernels.align_affine`): the position is measured against the first appearance,
so its error no longer grows with the track's age. A track whose alignment does not converge,
moves more than ``max_px`` from the KLT result or keeps a mean residual above ``max_err`` grey
levels has drifted or lost its surface (occlusion, silhouette) and is dropped.
"""
import cv2
import numpy as np

from .anchor_kernels import align_affine, extract_templates

__all__ = ["AnchorRefiner"]

_EMPTY = (np.zeros(0, np.int64), np.zeros((0, 1)), np.zeros((0, 4)))


class AnchorRefiner:
    """Per-camera anchor templates of the live tracks and their refinement.

    Parameters
    ----------
    half : int
        Template half size (the template is ``2 half + 1`` pixels square).
    max_px : float
        Largest accepted correction of the KLT position [px]; beyond it the track is dropped.
    max_err : float
        Largest accepted mean absolute residual of the aligned template [grey levels] (0: none).
    max_iter, eps : Gauss-Newton iterations and convergence step [px].
    """

    def __init__(self, half=7, max_px=2.0, max_err=0.0, max_iter=20, eps=0.03):
        if int(half) < 2 or not max_px > 0.0:
            raise ValueError(f"AnchorRefiner: half >= 2 and max_px > 0 required, got {half}, {max_px}")
        self.half = int(half)
        self.max_px = float(max_px)
        self.max_err = float(max_err)
        self.max_iter = int(max_iter)
        self.eps = float(eps)
        self._cams = {}          # cam -> (sorted ids, templates, affine)
        # counts of the refinement outcomes (kept: refined; dropped: the others)
        self.stats = dict.fromkeys(("refined", "far", "residual", "left_image", "singular",
                                    "not_converged"), 0)

    def _lookup(self, cam, ids):
        """Rows of ``ids`` in the camera's tables (-1: no template)."""
        tids = self._cams.get(cam, _EMPTY)[0]
        if tids.size == 0:
            return np.full(ids.shape[0], -1)
        pos = np.clip(np.searchsorted(tids, ids), 0, tids.size - 1)
        return np.where(tids[pos] == ids, pos, -1)

    def refine(self, cam, img, ids, uv):
        """Refined ``uv`` of the tracks ``ids`` in ``img`` (the pre-processed uint8 image) and the
        mask of the tracks to keep. Tracks without a usable template keep their KLT ``uv``."""
        ids = np.asarray(ids, np.int64)
        uv = np.ascontiguousarray(uv, np.float64)
        keep = np.ones(ids.shape[0], bool)
        if ids.size == 0:
            return uv, keep
        rows = self._lookup(cam, ids)
        if not (rows >= 0).any():
            return uv, keep
        tids, tmpl, aff = self._cams[cam]
        sel = np.flatnonzero(rows >= 0)
        sel = sel[np.isfinite(tmpl[rows[sel], 0])]
        if sel.size == 0:
            return uv, keep
        r = rows[sel]
        imf = np.ascontiguousarray(img, np.float32)
        gx = cv2.Scharr(imf, cv2.CV_32F, 1, 0, scale=1.0 / 32.0)
        gy = cv2.Scharr(imf, cv2.CV_32F, 0, 1, scale=1.0 / 32.0)
        uv_r, aff_r, res, status = align_affine(imf, gx, gy, np.ascontiguousarray(tmpl[r]), self.half,
                                            np.ascontiguousarray(uv[sel]), np.ascontiguousarray(aff[r]),
                                            self.max_iter, self.eps)
        ok = status == 0
        far = ok & (np.linalg.norm(uv_r - uv[sel], axis=1) > self.max_px)
        high = ok & ~far & (res > self.max_err) if self.max_err > 0.0 else np.zeros_like(ok)
        ok &= ~(far | high)
        st = self.stats
        st["refined"] += int(ok.sum())
        st["far"] += int(far.sum())
        st["residual"] += int(high.sum())
        for code, name in ((1, "left_image"), (2, "singular"), (3, "not_converged")):
            st[name] += int(np.count_nonzero(status == code))
        out = uv.copy()
        out[sel[ok]] = uv_r[ok]
        keep[sel[~ok]] = False
        aff[r[ok]] = aff_r[ok]
        return out, keep

    def register(self, cam, img, ids, uv):
        """End of a frame: keep the templates of the live tracks ``ids``, take the new tracks'
        (and those whose anchor patch left the image) from ``img`` at ``uv``."""
        ids = np.asarray(ids, np.int64)
        uv = np.ascontiguousarray(uv, np.float64)
        order = np.argsort(ids, kind="stable")
        ids, uv = ids[order], uv[order]
        rows = self._lookup(cam, ids)
        s = (2 * self.half + 1) ** 2
        tmpl = np.full((ids.size, s), np.nan)
        aff = np.zeros((ids.size, 4))
        have = rows >= 0
        if have.any():
            _, t_old, a_old = self._cams[cam]
            tmpl[have] = t_old[rows[have]]
            aff[have] = a_old[rows[have]]
        need = ~np.isfinite(tmpl[:, 0])
        if need.any():
            tmpl[need] = extract_templates(np.ascontiguousarray(img), np.ascontiguousarray(uv[need]), self.half)
            aff[need] = 0.0
        self._cams[cam] = (ids, tmpl, aff)
