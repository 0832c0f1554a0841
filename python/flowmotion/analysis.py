"""Predicted statistics of the translation estimators (Earnshaw & Blostein
1996 [EB] section 3) and the constrained Cramer-Rao lower bound.

Everything here is float64 numpy, computed from a noise-free flow field and
the flow noise level; nothing calls the device. The constraint vectors are
built exactly as the library builds them (libflowmotion/src/subspace.c): the
same mask coefficients c, the same grid of centres, normalised units
(q = (v, -u, uy - vx), s = (x, y, 1)), so that the predictions describe the
library's estimators and not an idealisation of them.

Notation: tau_i the noise-free constraints, delta_i = tau~_i - tau_i their
noise, zero-mean Gaussian (linear in the flow noise), with cross-covariance
C_ij = Cov(delta_i, delta_j) = sum_k c_ik c_jk Sigma_q_k ([EB] eq. 20, eq. 6 in
normalised units), non-zero whenever the patches of i and j overlap
(spacing S < mask size k). D~ = sum tau~ tau~^T and d~ its column-stacked
vector. For Gaussian delta (Isserlis' theorem):

    Cov(D_ab, D_cd) = sum_ij tau_ia tau_jc C_ij[b,d] + tau_ia tau_jd C_ij[b,c]
                             + tau_ib tau_jc C_ij[a,d] + tau_ib tau_jd C_ij[a,c]
                             + C_ij[a,c] C_ij[b,d] + C_ij[a,d] C_ij[b,c]

which is [EB] eq. 19 for every entry (eq. 19 writes out sigma_{2,6}); the
third-order moments vanish. Dithering adds independent N(0, sigma_d^2) along
s^_i, i.e. sigma_d^2 s^_i s^_i^T to C_ii (eq. 22), and the same formula then
gives eq. 23. Whitening maps d~ by N = M^-1/2 (x) M^-1/2 (eq. 24-27).

Eigenvector statistics (eq. 28-35) are those of matrix perturbation theory
around the mean matrix E[D] with eigenpairs (lambda_k, v_k):
G = sum_{k != 1} v_k v_k^T / (lambda_1 - lambda_k) (eq. 29, G_1 = V Delta_1 V^T),
first order dv1 = G dD v1 (eq. 28), Cov = G U Sigma_d U^T G with
U = [v_x I, v_y I, v_z I] (eq. 30-31); second order
E[d2 v1] = G E1 v1 - G G F1 v1 with E1 = E[dD G dD], F1 = E[(v1^T dD v1) dD]
(eq. 32-34; derived here from the standard expansion
(A - l1) v2 = -(dD - l1') v1' in intermediate normalisation v1^T v = 1, which
reproduces the paper's E1 and F1 entry by entry), plus -1/2 tr(Cov) v1 for the
unit normalisation of the estimate (which the paper leaves out: it changes
only the length of the mean, not its direction).

The whitened estimate T = M^-1/2 v~ / |M^-1/2 v~| is renormalised; its mean and
covariance come from sampling the sphere in whitened space (section 3.5.2): a
Gaussian pdf on the tangent plane (mean: the second-order mean of v~,
covariance: eq. 31 in whitened space), evaluated at equal-area points of a
spherical cap, each mapped back and renormalised, averaged with pdf weights.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import errors
from ._core import Camera

__all__ = ["subspace_mask", "constraint_centres", "Constraints", "constraints",
           "ConstraintStatistics", "constraint_statistics", "Prediction", "predict",
           "renormalised_moments", "Bound", "crlb", "tangent_basis", "SUBSPACE_PREDICTED"]

SUBSPACE_PREDICTED = ("biased", "dithered", "unbiased", "whitened")


# -- the library's mask and grid ----------------------------------------------
def _check_k(k, separable):
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"mask_size must be an integer, got {k!r}")
    if k < 3 or k % 2 == 0 or k > 31:
        raise ValueError(f"mask_size must be odd and in [3, 31], got {k}")
    if separable and k < 5:
        raise ValueError("the separable mask needs mask_size >= 5 (3 coefficients are all "
                         "annihilated by 1, dx, dx^2)")
    return int(k)


def _project_impulse(P):
    """c = e0 - P (P^T P)^-1 P^T e0 over the rows of P (the centre row is
    the middle one), scaled to unit sum of squares; as project_impulse in
    subspace.c."""
    n = P.shape[0]
    e0 = np.zeros(n)
    e0[n // 2] = 1.0
    a = np.linalg.solve(P.T @ P, P.T @ e0)
    c = e0 - P @ a
    norm = float(c @ c)
    if not norm > 1e-20:
        raise ValueError("mask too small for the quadratic annihilation")
    return c / math.sqrt(norm)


def subspace_mask(mask_size: int = 7, separable: bool = False) -> np.ndarray:
    """The k x k coefficients c of [EB] eq. 2 exactly as
    fm__plan_init_subspace builds them: the centre impulse minus its
    least-squares projection onto 1, dx, dy, dx^2, dx dy, dy^2 (dx, dy the
    offsets divided by r = k // 2), unit sum of squares; rows are dy, columns
    dx. ``separable``: c_x c_x^T with c_x the 1-D impulse minus its
    projection onto 1, dx, dx^2."""
    k = _check_k(mask_size, separable)
    r = k // 2
    d = (np.arange(k) - r) / r
    if separable:
        cx = _project_impulse(np.stack([np.ones(k), d, d * d], axis=1))
        return np.outer(cx, cx)
    dy, dx = np.meshgrid(d, d, indexing="ij")
    dx, dy = dx.ravel(), dy.ravel()
    P = np.stack([np.ones(k * k), dx, dy, dx * dx, dx * dy, dy * dy], axis=1)
    return _project_impulse(P).reshape(k, k)


def constraint_centres(width: int, height: int, mask_size: int = 7, spacing: int = 8):
    """Pixel rows and columns of the grid of constraint centres, as
    fm__plan_init_subspace places them: ncx = (W - k) // S + 1 centres,
    the first at r + ((W - k) - (ncx - 1) S) // 2 (likewise for rows)."""
    k = _check_k(mask_size, False)
    if isinstance(spacing, bool) or not isinstance(spacing, (int, np.integer)) or spacing < 1:
        raise ValueError(f"spacing must be a positive integer, got {spacing!r}")
    if width < k or height < k:
        raise ValueError(f"the image ({width} x {height}) is smaller than the {k} x {k} mask")
    r = k // 2
    ncx = (width - k) // spacing + 1
    ncy = (height - k) // spacing + 1
    x0 = r + ((width - k) - (ncx - 1) * spacing) // 2
    y0 = r + ((height - k) - (ncy - 1) * spacing) // 2
    return y0 + spacing * np.arange(ncy), x0 + spacing * np.arange(ncx)


def _flow_arrays(flow, camera, mask):
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
    f = np.asarray(flow)
    if f.ndim != 3 or f.shape[2] != 2 or f.dtype.kind != "f":
        raise ValueError(f"flow must be a float array of shape (H, W, 2), got {f.dtype} "
                         f"{f.shape}")
    if camera.dist:  # as the library: the pinhole resampling (flowmotion.distortion)
        from .distortion import undistort_flow
        f, camera, mask = undistort_flow(f, camera, mask), camera.pinhole, None
    f = f.astype(np.float64)
    h, w = f.shape[:2]
    valid = np.all(np.isfinite(f), axis=-1) & np.all(np.abs(f) <= 1e9, axis=-1)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != (h, w):
            raise ValueError(f"mask must have shape ({h}, {w}), got {m.shape}")
        if m.dtype.kind not in "biu":
            raise TypeError(f"mask must be boolean or integer, got {m.dtype}")
        valid &= m != 0
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = (cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy
    u = np.where(valid, f[..., 0], 0.0) / camera.fx
    v = np.where(valid, f[..., 1], 0.0) / camera.fy
    return x, y, u, v, valid


@dataclasses.dataclass(frozen=True, eq=False)
class Constraints:
    """The constraint vectors tau_i (n, 3) of the valid patches, their centre
    pixels (rows, cols) and normalised coordinates (x, y), the grid
    positions (grid_row, grid_col) and the settings they were built with."""

    tau: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    x: np.ndarray
    y: np.ndarray
    grid_row: np.ndarray
    grid_col: np.ndarray
    grid_shape: tuple
    coef: np.ndarray
    spacing: int
    camera: Camera

    @property
    def D(self) -> np.ndarray:
        """D = sum tau tau^T ([EB] eq. 5)."""
        return self.tau.T @ self.tau


def constraints(flow, camera: Camera, *, mask_size=7, spacing=8, separable=False,
                mask=None) -> Constraints:
    """tau_i = sum_j c_ij q_j, q = u x s ([EB] eq. 2-4) at the library's
    centres, float64; a patch holding any invalid pixel (NaN, Inf,
    |value| > 1e9, or mask 0) gives no constraint, as in the library."""
    x, y, u, v, valid = _flow_arrays(flow, camera, mask)
    h, w = x.shape
    c = subspace_mask(mask_size, separable)
    k = c.shape[0]
    r = k // 2
    rows, cols = constraint_centres(w, h, k, spacing)
    q = np.stack([v, -u, u * y - v * x], axis=-1)  # [EB] eq. 3
    tau = np.zeros((rows.size, cols.size, 3))
    ok = np.ones((rows.size, cols.size), dtype=bool)
    for dy in range(-r, r + 1):
        ri = rows + dy
        for dx in range(-r, r + 1):
            ci = cols + dx
            tau += c[dy + r, dx + r] * q[np.ix_(ri, ci)]
            ok &= valid[np.ix_(ri, ci)]
    gr, gc = np.nonzero(ok)
    R, C = rows[gr], cols[gc]
    return Constraints(tau=tau[ok], rows=R, cols=C, x=(C - camera.cx) / camera.fx,
                       y=(R - camera.cy) / camera.fy, grid_row=gr, grid_col=gc,
                       grid_shape=ok.shape, coef=c, spacing=int(spacing), camera=camera)


# -- noise of the constraints and of D ----------------------------------------
def _pair_blocks(cons: Constraints):
    """Ordered pairs (i, j) of constraints whose patches overlap and the
    3 x 3 blocks C_ij = Cov(delta_i, delta_j) for 1-pixel flow noise
    ([EB] eq. 20 with Sigma_q of eq. 6 in normalised units):
    Sigma_q = [[sv2, 0, -x sv2], [0, su2, -y su2], [-x sv2, -y su2, y^2 su2 + x^2 sv2]],
    su2 = 1/fx^2, sv2 = 1/fy^2."""
    cam, c, S = cons.camera, cons.coef, cons.spacing
    k = c.shape[0]
    r = k // 2
    su2, sv2 = 1.0 / cam.fx ** 2, 1.0 / cam.fy ** 2
    n = cons.tau.shape[0]
    ny, nx = cons.grid_shape
    index = -np.ones((ny, nx), dtype=np.int64)
    index[cons.grid_row, cons.grid_col] = np.arange(n)
    offs = np.arange(-r, r + 1, dtype=np.float64)
    DY, DX = np.meshgrid(offs, offs, indexing="ij")
    G = (k - 1) // S
    I_all, J_all, B_all = [], [], []
    for gy in range(-G, G + 1):
        for gx in range(-G, G + 1):
            oy, ox = gy * S, gx * S
            # w(d) = c[d] c[d - o] over offsets d from centre i
            shifted = np.zeros_like(c)
            ys = slice(max(0, oy), k + min(0, oy))
            yd = slice(max(0, -oy), k + min(0, -oy))
            xs = slice(max(0, ox), k + min(0, ox))
            xd = slice(max(0, -ox), k + min(0, -ox))
            shifted[ys, xs] = c[yd, xd]
            wgt = c * shifted
            W0, Wx, Wy = wgt.sum(), (wgt * DX).sum(), (wgt * DY).sum()
            Wxx, Wyy = (wgt * DX * DX).sum(), (wgt * DY * DY).sum()
            Ii = index[max(0, -gy):ny - max(0, gy), max(0, -gx):nx - max(0, gx)]
            Jj = index[max(0, gy):ny - max(0, -gy), max(0, gx):nx - max(0, -gx)]
            keep = (Ii >= 0) & (Jj >= 0)
            Ii, Jj = Ii[keep], Jj[keep]
            if Ii.size == 0:
                continue
            xi, yi = cons.x[Ii], cons.y[Ii]
            sx = W0 * xi + Wx / cam.fx
            sy = W0 * yi + Wy / cam.fy
            sxx = W0 * xi * xi + 2 * xi * Wx / cam.fx + Wxx / cam.fx ** 2
            syy = W0 * yi * yi + 2 * yi * Wy / cam.fy + Wyy / cam.fy ** 2
            B = np.zeros((Ii.size, 3, 3))
            B[:, 0, 0] = sv2 * W0
            B[:, 1, 1] = su2 * W0
            B[:, 0, 2] = B[:, 2, 0] = -sv2 * sx
            B[:, 1, 2] = B[:, 2, 1] = -su2 * sy
            B[:, 2, 2] = su2 * syy + sv2 * sxx
            I_all.append(Ii)
            J_all.append(Jj)
            B_all.append(B)
    return np.concatenate(I_all), np.concatenate(J_all), np.concatenate(B_all)


def _sig4_to_9(S4):
    """Cov(D_ab, D_cd) as (3,3,3,3) -> the 9 x 9 covariance of the
    column-stacked d (entry D_ab at index a + 3 b), [EB] eq. 18."""
    return S4.transpose(1, 0, 3, 2).reshape(9, 9)


def _sig9_to_4(S9):
    return S9.reshape(3, 3, 3, 3).transpose(1, 0, 3, 2)


@dataclasses.dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted statistics of one estimator's T. ``mean``: the normalised
    predicted mean; ``mean_raw``: the predicted mean of the unit estimates
    (length < 1); ``cov``: the predicted covariance; ``v1``: the
    eigenvector of the mean matrix (the asymptotic estimate); ``bias2``: the
    second-order term E[d2 v1] (eq. 32, in the estimator's own space);
    ``D_mean`` / ``Sigma_d``: E of the matrix whose eigenvector is taken and
    the 9 x 9 covariance of its vector form; ``eigenvalues`` of D_mean."""

    method: str
    mean: np.ndarray
    mean_raw: np.ndarray
    cov: np.ndarray
    v1: np.ndarray
    bias2: np.ndarray
    D_mean: np.ndarray
    Sigma_d: np.ndarray
    eigenvalues: np.ndarray
    cov_first_order: np.ndarray


def tangent_basis(t) -> np.ndarray:
    """An orthonormal 3 x 2 basis of the plane perpendicular to t."""
    t = np.asarray(t, dtype=np.float64)
    t = t / np.linalg.norm(t)
    a = np.eye(3)[int(np.argmin(np.abs(t)))]
    e1 = np.cross(t, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(t, e1)], axis=1)


def _eigen_moments(Dm, S4, ref):
    """First-order covariance (eq. 28-31) and second-order mean (eq. 32-35)
    of the smallest eigenvector of Dm + dD, E[dD] = 0, Cov(dD) = S4."""
    vals, V = np.linalg.eigh(Dm)
    if not vals[1] - vals[0] > 1e-12 * max(abs(vals[2]), 1e-300):
        raise errors.DegenerateError("the two smallest eigenvalues of the mean matrix "
                                     "coincide: the perturbation expansion does not apply")
    v1 = V[:, 0] * (1.0 if V[:, 0] @ ref >= 0 else -1.0)
    G = sum(np.outer(V[:, k], V[:, k]) / (vals[0] - vals[k]) for k in (1, 2))  # eq. 29
    U = np.kron(v1[None, :], np.eye(3))  # eq. 30: dD v1 = U d
    cov = G @ U @ _sig4_to_9(S4) @ U.T @ G  # eq. 31
    E1 = np.einsum("cd,acdb->ab", G, S4)  # eq. 33: E[dD G dD]
    F1 = np.einsum("c,d,cdab->ab", v1, v1, S4)  # eq. 34: E[(v1' dD v1) dD]
    bias2 = G @ E1 @ v1 - G @ G @ F1 @ v1  # eq. 32
    raw = v1 + bias2 - 0.5 * np.trace(cov) * v1  # unit normalisation, second order
    return vals, v1, cov, bias2, raw


def renormalised_moments(Mi, mean_w, cov_w, n=20000, radius_sigmas=6.0):
    """[EB] 3.5.2: mean and covariance of T = Mi v / |Mi v| when v (unit,
    whitened space) has a Gaussian pdf on the tangent plane at mean_w with
    covariance cov_w: equal-area (Fibonacci) points of the spherical cap
    within radius_sigmas standard deviations, weighted by the pdf (times
    the cos of the orthographic projection), mapped back and renormalised.
    Returns (mean of the unit vectors, its normalised direction, covariance)."""
    m = np.asarray(mean_w, float)
    m = m / np.linalg.norm(m)
    P = tangent_basis(m)
    Ct = P.T @ cov_w @ P
    ev = np.linalg.eigvalsh(Ct)
    if not ev[0] > 0:
        raise errors.DegenerateError("the whitened covariance is singular on the tangent plane")
    theta = min(radius_sigmas * math.sqrt(ev[1]), 0.5 * math.pi)
    i = np.arange(int(n)) + 0.5
    z = 1.0 - (1.0 - math.cos(theta)) * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    rad = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    u = (z[:, None] * m + rad[:, None] * (np.cos(phi)[:, None] * P[:, 0]
                                          + np.sin(phi)[:, None] * P[:, 1]))
    wt = u @ P
    dens = np.exp(-0.5 * np.einsum("ni,ij,nj->n", wt, np.linalg.inv(Ct), wt)) * z
    t = u @ Mi.T
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    wsum = dens.sum()
    mean = dens @ t / wsum
    dt = t - mean
    cov = np.einsum("n,ni,nj->ij", dens, dt, dt) / wsum
    return mean, mean / np.linalg.norm(mean), cov


class ConstraintStatistics:
    """Noise-free constraints of a field with the noise structure of D for
    flow noise sigma (pixels, i.i.d. on u and v); ``predict(method)`` gives
    the predicted statistics of the library's estimator of that name."""

    def __init__(self, flow, camera, sigma, *, mask_size=7, spacing=8, separable=False,
                 mask=None, T=None):
        sigma = float(sigma)
        if not (sigma > 0 and math.isfinite(sigma)):
            raise ValueError(f"sigma (flow noise std, pixels) must be positive, got {sigma}")
        self.sigma = sigma
        self.camera = camera
        self.cons = constraints(flow, camera, mask_size=mask_size, spacing=spacing,
                                separable=separable, mask=mask)
        if self.cons.tau.shape[0] < 3:
            raise errors.TooFewConstraintsError(
                f"{self.cons.tau.shape[0]} valid constraint(s); the prediction needs 3")
        self.T_ref = (np.array([0.0, 0.0, 1.0]) if T is None else
                      np.asarray(T, dtype=np.float64) / np.linalg.norm(T))
        self.I, self.J, self.B1 = _pair_blocks(self.cons)
        diag = self.I == self.J
        self.M = self.B1[diag].sum(axis=0)  # eq. 11 for sigma = 1 pixel
        self.D = self.cons.D

    def d_statistics(self, sigma_d=0.0):
        """E[D~] and Cov(D_ab, D_cd) (3,3,3,3) of the undithered (sigma_d = 0)
        or dithered matrix ([EB] eq. 9, 19-23); sigma_d in normalised units."""
        C = self.B1 * self.sigma ** 2
        tau = self.cons.tau
        if sigma_d > 0:
            s = np.stack([self.cons.x, self.cons.y, np.ones_like(self.cons.x)], axis=1)
            s /= np.linalg.norm(s, axis=1, keepdims=True)
            C = C.copy()
            diag = np.nonzero(self.I == self.J)[0]
            C[diag] += sigma_d ** 2 * np.einsum("pa,pb->pab", s[self.I[diag]], s[self.I[diag]])
        mean = self.D + C[self.I == self.J].sum(axis=0)
        ti, tj = tau[self.I], tau[self.J]
        S1 = np.einsum("pa,pc,pbd->abcd", ti, tj, C)
        S2 = np.einsum("pac,pbd->abcd", C, C)
        S4 = (S1 + S1.transpose(0, 1, 3, 2) + S1.transpose(1, 0, 2, 3)
              + S1.transpose(1, 0, 3, 2) + S2 + S2.transpose(0, 1, 3, 2))
        return mean, S4

    def whitening(self):
        """M^-1/2 and N = M^-1/2 (x) M^-1/2 ([EB] eq. 11, 26)."""
        vals, V = np.linalg.eigh(self.M)
        Mi = (V / np.sqrt(vals)) @ V.T
        return Mi, np.kron(Mi, Mi)

    def predict(self, method: str, sigma_d=None, n_sphere=20000) -> Prediction:
        """``method``: biased, dithered, unbiased or whitened (with or without
        the ``subspace-`` prefix). Unbiased assumes sigma known (as the
        library with option sigma_n); dithered uses the library's dithering
        level sigma_d = sigma / sqrt(fx fy) unless given."""
        name = method[len("subspace-"):] if method.startswith("subspace-") else method
        if name not in SUBSPACE_PREDICTED:
            raise ValueError(f"no prediction for method {method!r}; expected one of "
                             f"{', '.join(SUBSPACE_PREDICTED)}")
        if name == "dithered":
            sd = self.sigma / math.sqrt(self.camera.fx * self.camera.fy) \
                if sigma_d is None else float(sigma_d)
            Dm, S4 = self.d_statistics(sd)
        else:
            Dm, S4 = self.d_statistics(0.0)
        if name == "unbiased":
            Dm = Dm - self.sigma ** 2 * self.M  # eq. 10, 17: E[D^] = D
        if name != "whitened":
            vals, v1, cov, b2, raw = _eigen_moments(Dm, S4, self.T_ref)
            return Prediction(method=name, mean=raw / np.linalg.norm(raw), mean_raw=raw,
                              cov=cov, v1=v1, bias2=b2, D_mean=Dm, Sigma_d=_sig4_to_9(S4),
                              eigenvalues=vals, cov_first_order=cov)
        Mi, N = self.whitening()
        Dw = Mi @ Dm @ Mi  # eq. 12
        S9w = N @ _sig4_to_9(S4) @ N.T  # eq. 27
        ref_w = np.linalg.solve(Mi, self.T_ref)
        vals, vw, covw, b2, raww = _eigen_moments(Dw, _sig9_to_4(S9w), ref_w)
        raw, mean, cov = renormalised_moments(Mi, raww, covw, n=n_sphere)
        # first-order (delta method) covariance of the renormalised estimate
        t = Mi @ vw
        nt = np.linalg.norm(t)
        t /= nt
        Jr = (np.eye(3) - np.outer(t, t)) @ Mi / nt
        return Prediction(method=name, mean=mean, mean_raw=raw, cov=cov, v1=t, bias2=b2,
                          D_mean=Dw, Sigma_d=S9w, eigenvalues=vals,
                          cov_first_order=Jr @ covw @ Jr.T)


def constraint_statistics(flow, camera, sigma, **kw) -> ConstraintStatistics:
    """See ConstraintStatistics."""
    return ConstraintStatistics(flow, camera, sigma, **kw)


def predict(flow, camera, sigma, method="biased", *, T=None, mask_size=7, spacing=8,
            separable=False, mask=None, sigma_d=None, n_sphere=20000) -> Prediction:
    """Predicted mean and covariance of the library's ``subspace-<method>``
    estimate of T for the noise-free field ``flow`` under i.i.d. Gaussian
    flow noise ``sigma`` (pixels). ``T``: the truth, used to pick the sign of
    the eigenvector (default: positive z)."""
    st = ConstraintStatistics(flow, camera, sigma, mask_size=mask_size, spacing=spacing,
                              separable=separable, mask=mask, T=T)
    return st.predict(method, sigma_d=sigma_d, n_sphere=n_sphere)


# -- the constrained Cramer-Rao bound -----------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Bound:
    """Constrained CRLB: ``T`` (3 x 3, rank 2, on the tangent plane of
    |T| = 1) and ``omega`` (3 x 3, rad/frame squared); ``fisher``: the
    reduced 5 x 5 Fisher information in (tangent coordinates of T along
    ``basis``, Omega) after the depths are eliminated; ``n_pixels`` used."""

    T: np.ndarray
    omega: np.ndarray
    fisher: np.ndarray
    basis: np.ndarray
    n_pixels: int

    @property
    def rms_angle_deg(self) -> float:
        """sqrt(trace of the T bound) in degrees: the smallest RMS angular
        error an unbiased estimator can have (small-angle)."""
        return math.degrees(math.sqrt(max(float(np.trace(self.T)), 0.0)))


def crlb(camera: Camera, width: int, height: int, T, omega, depth, sigma, mask=None) -> Bound:
    """Constrained Cramer-Rao lower bound (Gorman & Hero 1990) on the
    covariance of unbiased estimates of the unit translation direction and of
    Omega, from the flow of the rigid scene (T, omega, depth) observed with
    i.i.d. Gaussian noise ``sigma`` (pixels) on u and v.

    Parameters: T (3), Omega (3) and the inverse depth rho_i = |T| / Z_i of
    every pixel (depth in the units of T as given; +inf allowed). Per pixel
    the flow (pixels) is F (rho_i A_i T + B_i Omega), F = diag(fx, fy), with
    Jacobian rows H_i = [rho_i F A_i, F B_i] and a_i = F A_i T for rho_i. The
    Fisher information is sum_i g_i^T g_i / sigma^2. Each rho_i enters one
    pixel only, so it is eliminated pixel by pixel (Schur complement):
        J = (1/sigma^2) sum_i H_i^T (I - a_i a_i^T / |a_i|^2) H_i,
    the information of the flow component perpendicular to A_i T. The
    constraint |T| = 1 has gradient (2T, 0); Gorman & Hero's bound is
    U (U^T J U)^-1 U^T with U spanning its null space, here T's tangent plane
    (basis P) and all of Omega: we write H_i in coordinates (P^T dT, dOmega).
    Without the constraint J would be singular (the scale of T trades
    against the depths). Vectorised over the pixels."""
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
    if camera.dist:
        raise ValueError("crlb is for the pinhole model: give camera.pinhole and, as mask, "
                         "the pinhole pixels a distorted camera's flow fills "
                         "(flowmotion.distortion.undistortion(camera, width, height).valid)")
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    T = np.asarray(T, dtype=np.float64)
    omega = np.asarray(omega, dtype=np.float64)
    if T.shape != (3,) or omega.shape != (3,):
        raise ValueError("T and omega must be 3-vectors")
    speed = float(np.linalg.norm(T))
    if not (speed > 0 and math.isfinite(speed)) or not np.all(np.isfinite(omega)):
        raise ValueError("T must be finite and non-zero, omega finite")
    sigma = float(sigma)
    if not (sigma > 0 and math.isfinite(sigma)):
        raise ValueError(f"sigma (flow noise std, pixels) must be positive, got {sigma}")
    Z = np.asarray(depth, dtype=np.float64)
    if Z.shape != (height, width):
        raise ValueError(f"depth must have shape ({height}, {width}), got {Z.shape}")
    ok = Z > 0  # excludes NaN; +inf (rho = 0) is allowed
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != (height, width):
            raise ValueError(f"mask must have shape ({height}, {width}), got {m.shape}")
        ok &= m != 0
    if not ok.any():
        raise errors.NoValidPixelsError("no pixel with a positive depth inside the mask")
    t = T / speed
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                             np.arange(height, dtype=np.float64))
    x = ((cols - camera.cx) / camera.fx)[ok]
    y = ((rows - camera.cy) / camera.fy)[ok]
    rho = speed / Z[ok]
    fx, fy = camera.fx, camera.fy
    one, zero = np.ones_like(x), np.zeros_like(x)
    P = tangent_basis(t)
    Ku = fx * np.stack([-one, zero, x], axis=1)  # rows of F A_i
    Kv = fy * np.stack([zero, -one, y], axis=1)
    Lu = fx * np.stack([x * y, -(1 + x * x), y], axis=1)  # rows of F B_i
    Lv = fy * np.stack([1 + y * y, -x * y, -x], axis=1)
    Hu = np.concatenate([rho[:, None] * (Ku @ P), Lu], axis=1)  # (N, 5)
    Hv = np.concatenate([rho[:, None] * (Kv @ P), Lv], axis=1)
    au, av = Ku @ t, Kv @ t
    a2 = au * au + av * av
    J = Hu.T @ Hu + Hv.T @ Hv
    g = a2 > 0
    Ha = au[g, None] * Hu[g] + av[g, None] * Hv[g]
    J -= (Ha / a2[g, None]).T @ Ha
    J /= sigma ** 2
    if np.linalg.cond(J) > 1e13:
        raise errors.DegenerateError("the Fisher information is singular: the flow does not "
                                     "determine T and Omega (e.g. all points at infinity)")
    Ji = np.linalg.inv(J)
    Ji = 0.5 * (Ji + Ji.T)
    return Bound(T=P @ Ji[:2, :2] @ P.T, omega=Ji[2:, 2:], fisher=J, basis=P,
                 n_pixels=int(ok.sum()))
