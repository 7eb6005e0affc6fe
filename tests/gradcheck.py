"""Finite-difference checks of autodiff gradients (float64), shared by the gradient tests."""
import torch


def central_difference(f, xs, i, d, eps):
    """Richardson-extrapolated central difference of scalar f along d in input i: error O(eps^4).

    Plain central differences over long contact rollouts are curvature-limited (error ~1e10·eps² there), which
    would hide a correct gradient behind a loose tolerance."""
    def diff(h):
        with torch.no_grad():
            plus = [y.detach() + (h * d if j == i else 0) for j, y in enumerate(xs)]
            minus = [y.detach() - (h * d if j == i else 0) for j, y in enumerate(xs)]
            return (f(*plus) - f(*minus)).item() / (2 * h)
    return (4.0 * diff(eps / 2) - diff(eps)) / 3.0


def check_directional(f, inputs, names, rng, eps=1e-6, tol=1e-4):
    """Compare autodiff and finite differences of scalar f(*inputs) along a random direction per input."""
    xs = [x.detach().clone().requires_grad_(True) for x in inputs]
    f(*xs).backward()
    for i, (x, name) in enumerate(zip(xs, names)):
        d = torch.tensor(rng.normal(size=x.shape))
        fd = central_difference(f, xs, i, d, eps)
        ad = (x.grad * d).sum().item()
        print(f"{name}: autodiff {ad:.8e} finite difference {fd:.8e}")
        assert abs(ad - fd) <= tol * max(abs(fd), 1e-8), name
