"""The torch MLP ensemble and its checkpoint (weights + JSON metadata).

An ensemble of ``n_members`` independent MLPs evaluated as one batched network: the
weights of each layer are stacked as (members, in, out) and applied with one ``baddbmm``,
so a single scenario and 20,000 scenarios both cost one forward pass.

Inputs (:func:`surrogate.domain.features`; ``ModelConfig.features`` names the set): one-hot
shape, the logs of height, length, speed and tyre factor (mapped to [-1, 1] with the log
bounds of the training domain) and 15 physics features of a linear vehicle model (linear
peak tyre force per axle, ground-force spectrum in 13 bands; already about [-1, 1]): the
22 of the "physics" set; the "modal" set adds 88 modal phase features (the ringing of the
truck's four modes over the lags between the profile's kinks, in [-1, 1]), and
"modal-kinks" the same with a half-sine's or Watts hump's lags between kinks it has not
got set to 0. Outputs: the
log indicators (ln of m/s), standardised with the training-set mean and standard
deviation: the 184 of :data:`surrogate.domain.OUTPUT_COLUMNS` (``outputs="all"``), or the
138 x, y and z ones of :data:`surrogate.domain.COMPONENT_COLUMNS` (``outputs="components"``,
from format version 4). Either way the prediction's "max" is the largest of x, y and z
(:func:`surrogate.domain.complete_outputs`). Both scalings are ``register_buffer``s, so
they travel in the ``state_dict`` and a checkpoint is self-contained.

Checkpoint directory::

    meta.json           format "humpvib-surrogate", format_version, architecture, bounds,
                        soil, vehicle, dataset hash, split, metrics, spread threshold,
                        versions, weights file name and its SHA-256
    model.safetensors   (if safetensors is installed) or
    weights.pt          a plain state_dict, read with torch.load(weights_only=True)

:func:`load_checkpoint` checks meta.json, the format version and the SHA-256 of the
weights file before reading a byte of it as tensors; nothing a user hands in is unpickled
(safetensors has no code path; ``weights_only=True`` refuses any non-tensor object).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import shutil
import tempfile
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import special
from torch import nn
from torch.nn import functional

from highfi.errors import InputError
from surrogate import domain
from surrogate.config import check_heads
from surrogate.paths import models_dir

FORMAT = "humpvib-surrogate"
FORMAT_VERSION = 5  # 2: 7 + 15 input features (physics features of domain.features);
#                    3: architecture records its feature set ("physics" or "modal";
#                       "modal-kinks" since, of the same width);
#                    4: and its outputs ("all" 184 or "components" 138);
#                    5: and its heads ("none", or "component" with trunk_layers)
EXPERTS_FORMAT_VERSION = 6  # a directory of one checkpoint per hump shape (surrogate.experts)
EXPERTS_KEY = "experts"     # its meta.json's map of the shapes' sub-directories
READ_FORMAT_VERSIONS = (2, 3, 4, 5, 6)  # 2 is of the "physics" set; 2 and 3 predict "all";
#                                         2-4 have no heads; 6 is an ensemble per shape
META_FILE = "meta.json"
SAFETENSORS_FILE = "model.safetensors"
TORCH_FILE = "weights.pt"
ACTIVATIONS = {"silu": nn.SiLU, "gelu": nn.GELU, "tanh": nn.Tanh}
# the same functions for the prediction path (Ensemble.folded)
ACTIVATION_FUNCTIONS = {"silu": functional.silu, "gelu": functional.gelu, "tanh": torch.tanh}
assert ACTIVATION_FUNCTIONS.keys() == ACTIVATIONS.keys()


def _silu_np(z: np.ndarray) -> np.ndarray:
    return np.multiply(z, special.expit(z), out=z)


def _gelu_np(z: np.ndarray) -> np.ndarray:   # torch's default (exact, erf) GELU
    return z * (np.float32(0.5) * (1 + special.erf(z * np.float32(1 / np.sqrt(2)))))


# and in numpy, for a few rows (FoldedEnsemble.forward_numpy); in place where they can be
NUMPY_ACTIVATIONS = {"silu": _silu_np, "gelu": _gelu_np,
                     "tanh": lambda z: np.tanh(z, out=z)}
assert NUMPY_ACTIVATIONS.keys() == ACTIVATIONS.keys()


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the ensemble (stored in meta.json as ``architecture``)."""

    n_features: int | None = None        # None: the width of ``features``
    n_outputs: int | None = None         # None: the width of ``outputs``
    hidden: tuple[int, ...] = (128, 128, 128)  # widths of the hidden layers
    n_members: int = 5                   # ensemble size (spread = uncertainty)
    activation: str = "silu"
    features: str = "physics"            # the input feature set (domain.FEATURE_SETS):
    #                                      "physics" one-hot shape (3) + 4 ln inputs +
    #                                      physics (15); "modal" those + modal phases (88);
    #                                      "modal-kinks" those of each shape's own kinks
    outputs: str = "all"                 # domain.NETWORK_OUTPUTS: "all" 184 (2 indicators
    #                                      x 4 components x 23 distances) or "components"
    #                                      138 (x, y, z; "max" is their largest)
    heads: str = "none"                  # "none", or a key of domain.HEAD_GROUPS: the
    #                                      first ``trunk_layers`` hidden layers shared, the
    #                                      others and the output layer one head per group
    trunk_layers: int | None = None      # with heads (None: all hidden layers but the last
    #                                      two, at least one); None without

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        width = domain.n_features(self.features)
        if self.n_features is None:
            object.__setattr__(self, "n_features", width)
        elif self.n_features != width:
            raise InputError(f"n_features = {self.n_features} does not match features = "
                             f"{self.features!r}, which has {width} columns")
        if self.outputs not in domain.NETWORK_OUTPUTS:
            raise InputError(f"outputs = {self.outputs!r} is not known; allowed values: "
                             f"{', '.join(domain.NETWORK_OUTPUTS)}")
        n_out = len(domain.NETWORK_OUTPUTS[self.outputs])
        if self.n_outputs is None:
            object.__setattr__(self, "n_outputs", n_out)
        elif self.n_outputs != n_out:
            raise InputError(f"n_outputs = {self.n_outputs} does not match outputs = "
                             f"{self.outputs!r}, which has {n_out} columns")
        if self.activation not in ACTIVATIONS:
            raise InputError(f"activation = {self.activation!r} is not known; allowed values: "
                             f"{', '.join(ACTIVATIONS)}")
        if self.n_members < 1 or any(h < 1 for h in self.hidden):
            raise InputError(f"n_members = {self.n_members} and hidden = {self.hidden} must be "
                             ">= 1")
        object.__setattr__(self, "trunk_layers", check_heads(
            self.heads, self.outputs, self.trunk_layers, self.hidden))

    @property
    def groups(self) -> list[np.ndarray]:
        """Each head's positions among the network's outputs ([all of them] without heads)."""
        if self.heads == "none":
            return [np.arange(self.n_outputs)]
        return domain.HEAD_GROUPS[self.heads]


class Ensemble(nn.Module):
    """``n_members`` MLPs as one batched module: (n, n_features) -> (members, n, n_outputs)
    standardised log outputs; :meth:`log_outputs` undoes the standardisation. With heads
    (``ModelConfig.heads``) each member's first ``trunk_layers`` hidden layers are shared
    and the rest, with the output layer, belong to one head per group of outputs
    (``head_weights``: (members, heads, in, out))."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        groups = config.groups
        sizes = (config.n_features, *config.hidden, len(groups[0]))
        m, n_g = config.n_members, len(groups)
        n_trunk = len(sizes) - 1 if config.heads == "none" else config.trunk_layers
        self.weights = nn.ParameterList()       # (members, in, out): shared by the heads
        self.biases = nn.ParameterList()
        self.head_weights = nn.ParameterList()  # (members, heads, in, out)
        self.head_biases = nn.ParameterList()
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            g = 1 if i < n_trunk else n_g
            w = torch.empty(m, g, a, b)
            for k in range(m):  # the nn.Linear default init, per member (and head)
                for h in range(g):
                    nn.init.kaiming_uniform_(w[k, h].T, a=math.sqrt(5))
            bound = 1 / math.sqrt(a)
            bias = torch.empty(m, g, 1, b).uniform_(-bound, bound)
            if i < n_trunk:
                self.weights.append(nn.Parameter(w[:, 0].contiguous()))
                self.biases.append(nn.Parameter(bias[:, 0].contiguous()))
            else:
                self.head_weights.append(nn.Parameter(w))
                self.head_biases.append(nn.Parameter(bias))
        # the heads' outputs, concatenated, back in the network's order
        self.register_buffer("order", torch.as_tensor(np.argsort(np.concatenate(groups))),
                             persistent=False)
        self.act = ACTIVATIONS[config.activation]()
        # feature scaling to [-1, 1] (log bounds of the domain) and output standardisation
        self.register_buffer("x_lo", torch.zeros(config.n_features))
        self.register_buffer("x_hi", torch.ones(config.n_features))
        self.register_buffer("y_mean", torch.zeros(config.n_outputs))
        self.register_buffer("y_std", torch.ones(config.n_outputs))

    def set_scalers(self, x_lo, x_hi, y_mean, y_std) -> None:
        with torch.no_grad():
            for name, val in (("x_lo", x_lo), ("x_hi", x_hi), ("y_mean", y_mean),
                              ("y_std", y_std)):
                getattr(self, name).copy_(torch.as_tensor(np.asarray(val), dtype=torch.float32))

    def scale_inputs(self, x: torch.Tensor) -> torch.Tensor:
        return 2 * (x - self.x_lo) / (self.x_hi - self.x_lo) - 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw features (n, n_features), or (members, n, n_features) with rows of its own
        for each member (training) -> standardised outputs (members, n, n_outputs)."""
        h = self.scale_inputs(x)
        if h.dim() == 2:
            h = h.unsqueeze(0).expand(self.config.n_members, -1, -1)
        last = len(self.weights) - 1 if not self.head_weights else len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = self.act(h)
        if self.head_weights:
            h = run_heads(h, self.head_weights, self.head_biases, self.act, self.order)
        return h

    def log_outputs(self, x: torch.Tensor) -> torch.Tensor:
        """Raw features -> ln of the indicators in m/s, (members, n, n_outputs)."""
        return self(x) * self.y_std + self.y_mean

    def folded(self) -> FoldedEnsemble:
        """The same function as :meth:`log_outputs` for prediction, on the x, y and z
        columns only (:data:`surrogate.domain.COMPONENT_COLUMNS`, 138): the input scaling
        folded into the first layer's weights and bias, the output standardisation into the
        last's (each head's, with heads; in float64, then rounded to float32), detached
        plain tensors. An "all" network's 46 "max" columns are dropped from its last layer:
        the prediction's "max" is the largest component
        (:func:`surrogate.domain.complete_outputs`), so they would never be read (a quarter
        of the last layer's work)."""
        ws = [w.detach().double() for w in self.weights]
        bs = [b.detach().double() for b in self.biases]
        hws = [w.detach().double() for w in self.head_weights]
        hbs = [b.detach().double() for b in self.head_biases]
        std, mean = self.y_std.double(), self.y_mean.double()
        if self.config.outputs == "all":
            keep = torch.from_numpy(domain.COMPONENT_J)
            ws[-1], bs[-1] = ws[-1][..., keep], bs[-1][..., keep]
            std, mean = std[keep], mean[keep]
        # 2 (x - lo) / (hi - lo) - 1 = x * s + t
        s = 2 / (self.x_hi.double() - self.x_lo.double())
        t = -self.x_lo.double() * s - 1
        bs[0] = bs[0] + torch.einsum("a,mab->mb", t, ws[0]).unsqueeze(1)
        ws[0] = ws[0] * s[:, None]
        if hws:   # each head's outputs: (heads, 1, out) of the scalers, per member alike
            cols = torch.as_tensor(np.stack(self.config.groups))
            hws[-1] = hws[-1] * std[cols][:, None, :]
            hbs[-1] = hbs[-1] * std[cols][:, None, :] + mean[cols][:, None, :]
        else:
            ws[-1] = ws[-1] * std
            bs[-1] = bs[-1] * std + mean
        m = self.config.n_members

        def flat(t: torch.Tensor) -> torch.Tensor:   # (members, heads, ...) -> (m x heads, ...)
            return t.reshape(m * t.shape[1], *t.shape[2:]).float().contiguous()

        return FoldedEnsemble(tuple(w.float().contiguous() for w in ws),
                              tuple(b.float().contiguous() for b in bs),
                              self.config.activation,
                              tuple(flat(w) for w in hws), tuple(flat(b) for b in hbs),
                              self.order if hws else None)


def run_heads(h: torch.Tensor, weights, biases, act, order: torch.Tensor) -> torch.Tensor:
    """The heads of a network (``ModelConfig.heads``) on the trunk's output ``h``
    (members, n, width): each head's layers (weights (members, heads, in, out) or already
    (members x heads, in, out); biases likewise), the activation between them, then the
    heads' outputs side by side in the network's order ``order`` -> (members, n, outputs)."""
    m, n, width = h.shape
    g = weights[0].shape[1] if weights[0].dim() == 4 else weights[0].shape[0] // m
    h = h.unsqueeze(1).expand(m, g, n, width).reshape(m * g, n, width)
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        h = torch.baddbmm(b.reshape(m * g, *b.shape[-2:]), h, w.reshape(m * g, *w.shape[-2:]))
        if i < last:
            h = act(h)
    return h.view(m, g, n, -1).permute(0, 2, 1, 3).reshape(m, n, -1)[..., order]


@dataclass(frozen=True)
class FoldedEnsemble:
    """An :class:`Ensemble` reduced to its layers for prediction (:meth:`Ensemble.folded`):
    raw features (n, n_features) -> ln of the x, y and z indicators in m/s (members, n,
    138, :data:`surrogate.domain.COMPONENT_COLUMNS` order).
    One ``baddbmm`` per layer and the activation between them, without the module
    machinery (which costs more than the arithmetic for one scenario); or the same in
    numpy (:meth:`forward_numpy`), for a few rows. With heads, ``weights`` are the
    trunk's (each followed by the activation) and ``head_weights`` the heads' layers as
    (members x heads, in, out), run as that many members and put back in order."""

    weights: tuple[torch.Tensor, ...]   # (members, in, out) per layer
    biases: tuple[torch.Tensor, ...]    # (members, 1, out) per layer
    activation: str                     # a key of ACTIVATION_FUNCTIONS
    head_weights: tuple[torch.Tensor, ...] = ()  # (members x heads, in, out) per layer
    head_biases: tuple[torch.Tensor, ...] = ()   # (members x heads, 1, out) per layer
    order: torch.Tensor | None = None   # the heads' outputs side by side -> network order

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        h = x.unsqueeze(0).expand(len(self.weights[0]), -1, -1)
        act = ACTIVATION_FUNCTIONS[self.activation]
        if self.head_weights:
            for w, b in zip(self.weights, self.biases, strict=True):
                h = act(torch.baddbmm(b, h, w))
            return run_heads(h, self.head_weights, self.head_biases, act, self.order)
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = act(torch.baddbmm(b, h, w))
        return torch.baddbmm(self.biases[-1], h, self.weights[-1])

    def forward_numpy(self, x: np.ndarray) -> np.ndarray:
        """:meth:`__call__` in numpy float32 (views of the same weights), equal to float32
        rounding (the sums run in another order). For a few rows it is faster: no torch
        dispatch, no thread-pool hand-over (one scenario: 0.25 against 0.3-0.4 ms)."""
        h = np.asarray(x, dtype=np.float32)[None]
        act = NUMPY_ACTIVATIONS[self.activation]
        ws, bs, hws, hbs = self._numpy_layers
        trunk = len(ws) if hws else len(ws) - 1
        for w, b in zip(ws[:trunk], bs[:trunk], strict=True):
            z = np.matmul(h, w)
            z += b
            h = act(z)
        if not hws:
            z = np.matmul(h, ws[-1])
            z += bs[-1]
            return z
        m, n, width = h.shape
        g = len(hws[0]) // m
        h = np.broadcast_to(h[:, None], (m, g, n, width)).reshape(m * g, n, width)
        for i, (w, b) in enumerate(zip(hws, hbs, strict=True)):
            z = np.matmul(h, w)
            z += b
            h = act(z) if i < len(hws) - 1 else z
        return h.reshape(m, g, n, -1).transpose(0, 2, 1, 3).reshape(m, n, -1)[
            ..., self.order.numpy()]

    @functools.cached_property
    def _numpy_layers(self) -> tuple[tuple[np.ndarray, ...], ...]:
        return tuple(tuple(t.numpy() for t in ts) for ts in
                     (self.weights, self.biases, self.head_weights, self.head_biases))


# ----------------------------------------------------------------------- checkpoints

def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _have_safetensors() -> bool:
    try:
        import safetensors.torch  # noqa: F401
    except ImportError:
        return False
    return True


def versions() -> dict[str, str]:
    import platform

    import highfi

    return {"code": highfi.__version__, "torch": torch.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def save_checkpoint(model: Ensemble, out_dir: str | Path, meta: dict, *,
                    weights_format: str = "auto") -> Path:
    """Write ``model`` and ``meta`` (architecture, versions, format and the weights file
    with its hash are added) to ``out_dir``, atomically: a temporary sibling directory
    renamed into place, so ``out_dir`` is either the old or the complete new checkpoint.

    ``weights_format``: "safetensors", "torch" or "auto" (safetensors when installed).
    """
    out = Path(out_dir)
    if weights_format == "auto":
        weights_format = "safetensors" if _have_safetensors() else "torch"
    if weights_format not in ("safetensors", "torch"):
        raise InputError(f"weights_format = {weights_format!r} is not known; allowed values: "
                         "auto, safetensors, torch")
    with staged_dir(out) as tmp:
        state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        if weights_format == "safetensors":
            from safetensors.torch import save_file

            fname = SAFETENSORS_FILE
            # one metadata entry: safetensors writes its metadata in a random order
            # (safetensors/safetensors#584), so two entries would make the same weights
            # two files of different SHA-256 (the version is meta.json's)
            save_file(state, str(tmp / fname), metadata={"format": FORMAT})
        else:
            fname = TORCH_FILE
            torch.save(state, tmp / fname)
        full = dict(meta)
        full.update({
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "architecture": asdict(model.config) | {"hidden": list(model.config.hidden)},
            "weights": {"file": fname, "sha256": _sha256(tmp / fname)},
        })
        full.setdefault("versions", versions())
        (tmp / META_FILE).write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
    return out


@contextlib.contextmanager
def staged_dir(dst: str | Path):
    """Write a directory atomically: yields an empty temporary sibling of ``dst`` to fill,
    which replaces ``dst`` (:func:`replace_dir`) when the block ends without an exception
    and is removed when it raises, so ``dst`` is either the old or the complete new one."""
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dst.parent, prefix=f".{dst.name}.tmp-"))
    try:
        yield tmp
        replace_dir(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_dir(src: Path, dst: Path) -> None:
    """Move directory ``src`` to ``dst``, replacing an existing ``dst`` with two renames
    (``dst`` never holds a half-written mix of old and new files).

    The moved tree is made readable by everyone first (directories 0755, files 0644): a
    ``mkdtemp`` directory and safetensors' weights file are private to their owner, and a
    model or Green's functions are for every user of the install (the app's, say)."""
    src, dst = Path(src), Path(dst)
    for root, _dirs, files in os.walk(src):
        os.chmod(root, 0o755)
        for f in files:
            os.chmod(os.path.join(root, f), 0o644)
    old = None
    if dst.exists():
        old = Path(tempfile.mkdtemp(dir=dst.parent, prefix=f".{dst.name}.old-"))
        os.rmdir(old)
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def refusal(path: Path, why: str) -> InputError:
    """The error for a file or directory that is not a usable checkpoint (why names the
    defect); shared by the weights (here) and the correction table (predict.py)."""
    return InputError(f"model {str(path)!r} is not a usable surrogate checkpoint: {why}")


def read_meta(ckpt_dir: str | Path, *, experts: bool = False) -> dict:
    """Parse and check meta.json of a checkpoint directory (format, version, weights entry).
    An ensemble per hump shape (format version 6, :data:`EXPERTS_KEY`, surrogate.experts)
    has no weights of its own: refused unless ``experts``, then returned as it is (its
    shapes' checkpoints are read and checked by :func:`surrogate.experts.load_experts`)."""
    d = Path(ckpt_dir)
    mp = d / META_FILE
    if not d.is_dir():
        raise refusal(d, f"expected a directory holding {META_FILE} and {SAFETENSORS_FILE} "
                         f"or {TORCH_FILE}")
    if not mp.is_file():
        raise refusal(d, f"{META_FILE} is missing")
    try:
        meta = json.loads(mp.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise refusal(d, f"{META_FILE} does not parse as JSON ({exc})") from None
    fmt = meta.get("format") if isinstance(meta, dict) else None
    if fmt != FORMAT:
        raise refusal(d, f"{META_FILE} has format = {fmt!r}; expected {FORMAT!r}")
    if meta.get("format_version") not in READ_FORMAT_VERSIONS:
        raise refusal(d, f"format_version = {meta.get('format_version')!r}; this code reads "
                         f"format_version {' and '.join(map(str, READ_FORMAT_VERSIONS))} "
                         "(retrain or use a matching version)")
    if (meta["format_version"] == EXPERTS_FORMAT_VERSION) != (EXPERTS_KEY in meta):
        raise refusal(d, f"{META_FILE}: format_version {EXPERTS_FORMAT_VERSION} and "
                         f"{EXPERTS_KEY!r} go together (an ensemble per hump shape)")
    if EXPERTS_KEY in meta:
        if not experts:
            raise refusal(d, "it is an ensemble per hump shape (surrogate experts): load it "
                             "with load_model, or give one of its shapes' sub-directories")
        for key in ("bounds", "soil"):
            if key not in meta:
                raise refusal(d, f"{META_FILE}: {key!r} is missing")
        return meta
    w = meta.get("weights")
    if (not isinstance(w, dict) or w.get("file") not in (SAFETENSORS_FILE, TORCH_FILE)
            or not isinstance(w.get("sha256"), str)):
        raise refusal(d, f"{META_FILE}: weights must name {SAFETENSORS_FILE} or {TORCH_FILE} "
                         "with its sha256")
    for key in ("architecture", "bounds", "soil"):
        if key not in meta:
            raise refusal(d, f"{META_FILE}: {key!r} is missing")
    return meta


def _read_state(path: Path, fname: str) -> dict[str, torch.Tensor]:
    wp = path / fname
    if fname == SAFETENSORS_FILE:
        try:
            from safetensors import SafetensorError
            from safetensors.torch import load_file
        except ImportError:
            raise refusal(path, f"{fname} needs the safetensors package "
                                "(pip install safetensors)") from None
        try:
            return load_file(str(wp))
        except (SafetensorError, OSError, ValueError) as exc:
            raise refusal(path, f"{fname} cannot be read ({exc})") from None
    # torch.save writes a zip archive; anything else (a bare pickle, a truncated file) is
    # refused before torch sees it, and weights_only=True admits tensors and containers only.
    if not zipfile.is_zipfile(wp):
        raise refusal(path, f"{fname} is not a torch zip archive")
    try:
        state = torch.load(wp, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - UnpicklingError, RuntimeError, EOFError, ...
        raise refusal(path, f"{fname} is not a plain tensor state_dict "
                            f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor)
                                              for v in state.values()):
        raise refusal(path, f"{fname} does not hold a state_dict of tensors")
    return state


def load_checkpoint(ckpt_dir: str | Path, meta: dict | None = None) -> tuple[Ensemble, dict]:
    """(model in eval mode, meta) from a checkpoint directory, or :class:`InputError`;
    ``meta``: its meta.json as :func:`read_meta` gave it, if the caller has read it."""
    d = Path(ckpt_dir)
    meta = read_meta(d) if meta is None else meta
    fname = meta["weights"]["file"]
    wp = d / fname
    if not wp.is_file():
        raise refusal(d, f"{fname} is missing")
    digest = _sha256(wp)
    if digest != meta["weights"]["sha256"]:
        raise refusal(d, f"{fname} has SHA-256 {digest[:12]}..., meta.json records "
                         f"{meta['weights']['sha256'][:12]}... (truncated or replaced file)")
    arch = dict(meta["architecture"])
    try:
        config = ModelConfig(**{k: arch[k] for k in ("n_features", "n_outputs", "hidden",
                                                     "n_members", "activation")},
                             features=arch.get("features", "physics"),
                             outputs=arch.get("outputs", "all"),
                             heads=arch.get("heads", "none"),
                             trunk_layers=arch.get("trunk_layers"))
    except (KeyError, TypeError, InputError) as exc:
        raise refusal(d, f"{META_FILE}: bad architecture ({exc})") from None
    state = _read_state(d, fname)
    model = Ensemble(config)
    expected = {k: v.shape for k, v in model.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()}
    if set(got) != set(expected) or any(tuple(expected[k]) != got[k] for k in got):
        raise refusal(d, f"{fname}: tensor names or shapes do not match the architecture")
    model.load_state_dict({k: v.to(torch.float32) for k, v in state.items()})
    model.eval()
    return model, meta


# ------------------------------------------------------------------------ locations

def registered_models() -> list[str]:
    """Soil ids with a registered surrogate under ``data/models/`` (what the app lists)."""
    root = models_dir()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir()
                  if p.is_dir() and not p.name.startswith(".") and (p / META_FILE).is_file())


def resolve_model_path(soil_or_path: str | Path) -> Path:
    """A path to a checkpoint directory (or to a file inside one), or a soil id that
    resolves to ``data/models/<soil id>/``."""
    p = Path(soil_or_path)
    if isinstance(soil_or_path, Path) or os.sep in str(soil_or_path) or p.exists():
        if p.is_file():
            if p.name in (META_FILE, SAFETENSORS_FILE, TORCH_FILE):
                return p.parent
            raise refusal(p, f"expected a checkpoint directory (with {META_FILE}), "
                             "not a single file")
        return p
    reg = models_dir() / str(soil_or_path)
    if not reg.is_dir():
        known = registered_models()
        raise InputError(f"soil = {str(soil_or_path)!r} has no registered surrogate under "
                         f"{models_dir()}; registered: {', '.join(known) or 'none'} "
                         "(train one with: surrogate retrain --soil FILE)")
    return reg
