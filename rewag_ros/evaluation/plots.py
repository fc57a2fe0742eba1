"""
Figures of an offline run (matplotlib, Agg): trajectory / error / spread / particle-cloud plots.

`plot_run` takes the per-update record of `rewag_ros.evaluation.bag_eval.replay` and the tile DB
(for its satellite overview and bounds) and writes ``trajectory.png``, ``error.png``,
``spread.png`` and ``particles.png`` into the report directory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _ellipse(mean: np.ndarray, cov: np.ndarray, k: float = 2.0, n: int = 48) -> np.ndarray:
    """Points ``(n, 2)`` of the ``k``-sigma ellipse of a 2-D Gaussian."""
    evals, evecs = np.linalg.eigh(0.5 * (cov + cov.T))
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], 1)
    return mean + k * (circle * np.sqrt(np.clip(evals, 0, None))) @ evecs.T


def _map(ax, db, alpha: float = 0.85) -> None:
    img, bounds = db.overview()
    xmin, ymin, xmax, ymax = bounds
    if img is not None:
        ax.imshow(img, extent=(xmin, xmax, ymin, ymax), origin='upper', alpha=alpha)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect('equal')
    ax.set_xlabel('east (m)')
    ax.set_ylabel('north (m)')


def _zoom(ax, pts: np.ndarray, margin: float) -> None:
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    c, r = (lo + hi) / 2, max(hi - lo) / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)


def plot_run(rec: dict, db, out: Path, title: str = '') -> list[Path]:
    """Write the four figures of one run; return their paths."""
    plt = _plt()
    out = Path(out)
    est, truth, cov = rec['est'], rec['truth'], rec['cov']
    err = np.hypot(*(est - truth).T)
    steps = np.arange(1, len(err) + 1)
    paths = []

    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5))
    for ax, zoom in zip(axes, (False, True)):
        _map(ax, db)
        ax.plot(*rec['gt_path'].T, '-', color='lime', lw=2, label='ground truth')
        ax.plot(*est.T, '.-', color='red', lw=1, ms=3, label='estimate')
        every = max(1, len(est) // 25)
        for i in range(0, len(est), every):
            ax.plot(*_ellipse(est[i], cov[i]).T, '-', color='orange', lw=0.8,
                    label='2σ' if i == 0 else None)
        ax.plot(*truth[0], 'o', color='lime', mec='k', ms=7, label='start')
        if zoom:
            _zoom(ax, np.vstack([rec['gt_path'], est[len(est) // 2:]]), 5 * db.tile_size_m)
            ax.set_title('zoom on the drive')
        else:
            ax.set_title(title or 'trajectory')
            ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    paths.append(out / 'trajectory.png')
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    for name, ys, label in (('error', err, 'position error (m)'),
                            ('spread', rec['spread'], 'particle RMS spread (m)')):
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.semilogy(steps, np.maximum(ys, 1e-2), '-', color='C0' if name == 'error' else 'C1')
        ax.axhline(db.tile_size_m, color='gray', ls='--', lw=1,
                   label=f'tile size {db.tile_size_m:.0f} m')
        _shade_states(ax, rec.get('state'))
        ax.set_xlabel('update')
        ax.set_ylabel(label)
        ax.set_title(f'{title} — {label}')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths.append(out / f'{name}.png')
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 7))
    _map(ax, db)
    p, w = rec['particles'], rec['weights']
    ax.scatter(p[:, 0], p[:, 1], s=2, c=w, cmap='autumn', alpha=0.6, label='particles')
    ax.plot(*truth[-1], '*', color='lime', mec='k', ms=14, label='truth')
    ax.plot(*est[-1], 'x', color='blue', ms=10, mew=2, label='estimate')
    _zoom(ax, np.vstack([p, truth[-1:]]), 2 * db.tile_size_m)
    ax.set_title(f'final particle cloud (error {err[-1]:.1f} m)')
    ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    paths.append(out / 'particles.png')
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _shade_states(ax, states) -> None:
    """Shade the updates whose lock state was ``tracking`` (green) or ``lost`` (orange)."""
    if states is None:
        return
    for name, colour in (('tracking', 'tab:green'), ('lost', 'tab:orange')):
        hit = np.flatnonzero(np.asarray(states) == name)
        for i, k in enumerate(hit):
            ax.axvspan(k + 0.5, k + 1.5, color=colour, alpha=0.12, lw=0,
                       label=f'state {name}' if i == 0 else None)


def plot_ideal(rec: dict, path: Path, title: str = '') -> Path:
    """Filter spread and error against the ideal shifted-path posterior's, per update."""
    plt = _plt()
    ideal = rec['ideal']
    n = ideal['updates']
    steps = np.arange(1, n + 1)
    err = np.hypot(*(rec['est'][:n] - rec['truth'][:n]).T)
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for ax, filt, ide, label in ((axes[0], rec['spread'][:n], ideal['spread_m'], 'RMS spread'),
                                 (axes[1], err, ideal['error_m'], 'error of the mean')):
        ax.semilogy(steps, np.maximum(filt, 1e-1), '-', color='C1', label='particle filter')
        ax.semilogy(steps, np.maximum(ide, 1e-1), '--', color='k',
                    label=f"ideal posterior ({ideal['hypotheses']:,} shifted paths)")
        ax.axhline(ideal['converged_spread_m'], color='gray', ls=':', lw=1)
        ax.set_ylabel(f'{label} (m)')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title(f"{title}: ideal posterior converged after "
                      f"{ideal['convergence_step']} updates")
    axes[1].set_xlabel('update')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_likelihood_map(lm: dict, truth, db, measurement, path: Path, info: dict) -> Path:
    """Similarity map (left), its likelihood (middle) and the similarity histogram (right)."""
    plt = _plt()
    xs, ys, sim = lm['xs'], lm['ys'], lm['sim']
    ext = (xs[0] - (xs[1] - xs[0]) / 2 if len(xs) > 1 else xs[0] - 1,
           xs[-1] + (xs[1] - xs[0]) / 2 if len(xs) > 1 else xs[0] + 1,
           ys[0] - (ys[1] - ys[0]) / 2 if len(ys) > 1 else ys[0] - 1,
           ys[-1] + (ys[1] - ys[0]) / 2 if len(ys) > 1 else ys[0] + 1)
    ll = np.where(np.isfinite(sim), -np.square(1 - sim) / (2 * measurement.sigma ** 2), np.nan)
    like = np.exp(ll - np.nanmax(ll))
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.5))
    for ax, img, name, cmap in ((axes[0], sim, 'cosine similarity', 'viridis'),
                                (axes[1], like, f'likelihood (σ={measurement.sigma})', 'magma')):
        _map(ax, db, alpha=0.5)
        h = ax.imshow(img, extent=ext, origin='lower', cmap=cmap, alpha=0.75)
        fig.colorbar(h, ax=ax, fraction=0.046)
        ax.plot(*np.asarray(truth), '*', color='lime', mec='k', ms=14)
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_title(name)
    v = sim[np.isfinite(sim)]
    axes[2].hist(v, bins=60, color='C0', alpha=0.8)
    if np.isfinite(info.get('sim_at_truth', np.nan)):
        axes[2].axvline(info['sim_at_truth'], color='lime', lw=2, label='at truth')
        axes[2].legend()
    axes[2].set_xlabel('cosine similarity')
    frac = info.get('fraction_above_truth')
    frac_txt = 'n/a' if frac is None else f'{100.0 * frac:.1f} %'
    axes[2].set_title(f'update {info["update"]}: {frac_txt} of the map scores above the truth',
                      fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def plot_calibration(cal, sims: dict, sequences: list, path: Path) -> Path:
    """``rewag calibrate``: similarity histograms + fitted models, drive autocorrelation."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    bins = np.linspace(-1.0, 1.0, 81)
    s = np.linspace(-1.0, 1.0, 400)
    for key, colour, (m, sd) in (('true', 'tab:green', (cal.true_mean, cal.true_std)),
                                 ('near', 'tab:orange', (cal.near_mean, cal.near_std)),
                                 ('far', 'tab:red', (cal.far_mean, cal.far_std))):
        v = np.asarray(sims[key], float)
        a.hist(v[np.isfinite(v)], bins=bins, density=True, alpha=0.35, color=colour,
               label=f'{key} ({np.isfinite(v).sum()})')
        a.plot(s, np.exp(-0.5 * ((s - m) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)), color=colour)
    a.set_xlabel('cosine similarity')
    a.set_title(f'sigma {cal.sigma:.3f}, effective {cal.effective_sigma:.3f}')
    a.legend()
    from rewag_ros.localization.calibration import MAX_LAG
    if sequences:
        xs = [np.asarray(x, float) - np.mean(x) for x in sequences if len(x) > 2]
        var = sum(float(np.dot(x, x)) for x in xs)
        lags = np.arange(0, min(MAX_LAG, max(len(x) for x in xs) - 1))
        rho = [sum(float(np.dot(x[:len(x) - k], x[k:])) for x in xs if len(x) > k) / var
               for k in lags]
        b.bar(lags, rho, color='tab:blue')
        b.axhline(0.0, color='k', lw=0.5)
    b.set_xlabel('lag (updates)')
    b.set_ylabel('autocorrelation of log-likelihood difference')
    b.set_title(f'looks per update {cal.looks_per_update:.3f}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
