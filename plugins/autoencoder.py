"""The ``autoencoder`` feature space: a small convolutional autoencoder's bottleneck (torch, CPU).

The images are averaged down to ``image_size`` pixels (mouth shape lives in the low
frequencies, and it makes training four times cheaper at 64 -> 32), the mean image is
subtracted, and a three-layer strided-convolution encoder maps them to ``n_components``
numbers; a mirrored decoder is trained to reconstruct them (mean squared error, Adam).

Determinism: the fit runs under ``torch.use_deterministic_algorithms(True)``, a fixed
thread count and a seeded RNG forked from the global one, and restores all three
afterwards, so the same ``random_state`` and ``n_threads`` on the same machine give the
same features, and the caller's torch settings are untouched.

The trained weights save and load with ``torch.save`` / ``torch.load(weights_only=True)``
(:meth:`AutoencoderFeatures.save_weights`, :meth:`AutoencoderFeatures.load_weights`), and
the feature-space cache stores them as numpy arrays (:meth:`AutoencoderFeatures.get_state`).
"""

from __future__ import annotations

import contextlib
import json

import numpy as np

from toolkit.errors import MissingDependencyError, PluginError
from toolkit.features import FeatureExtractor
from toolkit.features.preprocessing import box_sums
from toolkit.files import atomic_path
from toolkit.progress import progress

WEIGHTS_FORMAT = 1


def _import_torch():
    try:
        import torch
    except ImportError as e:
        raise MissingDependencyError("torch", "torch", "the 'autoencoder' feature space") from e
    return torch


def build_networks(n_components: int, channels, image_size: int):
    """Encoder and decoder as ``torch.nn.Sequential`` (picklable: no custom classes).

    Parameters
    ----------
    n_components : int
        Bottleneck width.
    channels : sequence of 3 int
        Feature maps after each of the three stride-2 convolutions.
    image_size : int
        Input height and width, a multiple of 8.

    Returns
    -------
    encoder : maps (n, 3, s, s) to (n, n_components)
    decoder : maps (n, n_components) to (n, 3, s, s)
    """
    torch = _import_torch()
    nn = torch.nn
    c1, c2, c3 = (int(c) for c in channels)
    side = image_size // 8
    flat = c3 * side * side
    encoder = nn.Sequential(
        nn.Conv2d(3, c1, 4, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(c1, c2, 4, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(c2, c3, 4, stride=2, padding=1), nn.ReLU(),
        nn.Flatten(), nn.Linear(flat, n_components),
    )
    decoder = nn.Sequential(
        nn.Linear(n_components, flat), nn.ReLU(), nn.Unflatten(1, (c3, side, side)),
        nn.ConvTranspose2d(c3, c2, 4, stride=2, padding=1), nn.ReLU(),
        nn.ConvTranspose2d(c2, c1, 4, stride=2, padding=1), nn.ReLU(),
        nn.ConvTranspose2d(c1, 3, 4, stride=2, padding=1),
    )
    return encoder, decoder


@contextlib.contextmanager
def _reproducible(torch, seed: int, threads: int):
    """Deterministic kernels, a fixed thread count and a private seed; all restored after."""
    was_det = torch.are_deterministic_algorithms_enabled()
    was_threads = torch.get_num_threads()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torch.use_deterministic_algorithms(True)
        torch.set_num_threads(threads)
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(was_det)
            torch.set_num_threads(was_threads)


class AutoencoderFeatures(FeatureExtractor):
    """Bottleneck coordinates of a convolutional autoencoder trained on the images.

    Parameters
    ----------
    n_components : int, default 12
        Bottleneck width.
    image_size : int, default 32
        Images are area-averaged to this size first (a multiple of 8).
    channels : tuple of 3 int, default (8, 16, 32)
        Small on purpose: 20000 images x 10 epochs must train in under a minute on one
        CPU core.
    epochs : int, default 10
    batch_size : int, default 128
    learning_rate : float, default 2e-3
    n_threads : int, default 1
        torch threads during fit and transform. Part of what makes a result reproducible;
        one thread is also the fastest on a shared machine (two threads on two busy cores
        measured 4 to 15 times slower here).
    random_state : int, default 0

    Attributes
    ----------
    encoder_, decoder_ : torch.nn.Sequential
    mean_ : ndarray of shape (3, image_size, image_size), float32
        Mean training image, subtracted before encoding.
    loss_curve_ : list of float
        Mean training loss per epoch.
    """

    name = "autoencoder"
    version = "2"

    def __init__(self, n_components=12, image_size=32, channels=(8, 16, 32), epochs=10,
                 batch_size=128, learning_rate=2e-3, n_threads=1, random_state=0):
        self.n_components = n_components
        self.image_size = image_size
        self.channels = channels
        self.epochs = epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.n_threads = n_threads
        self.random_state = random_state

    def _threads(self) -> int:
        return max(1, int(self.n_threads or 1))

    def _prepare(self, torch, images):
        """uint8 (n, h, w, 3) -> a compact (n, 3, s, s) tensor and the factor that scales
        it to [0, 1].

        When ``h`` and ``w`` are multiples of ``s`` (at most 16 times it), the exact area
        averages are kept as uint16 block sums (:func:`toolkit.features.preprocessing.box_sums`:
        60000 images of 32 x 32 are 368 MB, against 737 MB as float32), and each batch
        becomes float only when it is used; otherwise the float32 area-resized images,
        written chunk by chunk into one tensor.
        """
        n, h, w = images.shape[:3]
        size = int(self.image_size)
        f = h // size
        if h == w and h % size == 0 and 1 <= f <= 16:
            sums = box_sums(images, f)  # (n, s, s, 3) uint16, chunked
            # torch has no uint16 arithmetic everywhere: int32 would double it, so the
            # sums stay uint16 in numpy and batches are taken from there
            return np.ascontiguousarray(sums.transpose(0, 3, 1, 2)), 1.0 / (255.0 * f * f)
        out = torch.empty((n, 3, size, size), dtype=torch.float32)
        for start in range(0, n, 1024):  # bounds the float copy of the full-size images
            part = torch.from_numpy(np.ascontiguousarray(images[start:start + 1024]))
            part = part.permute(0, 3, 1, 2).float().div_(255.0)
            out[start:start + len(part)] = torch.nn.functional.interpolate(
                part, size=(size, size), mode="area")
        return out.numpy(), 1.0

    @staticmethod
    def _batch(torch, compact, scale, index, mean=None):
        """Rows ``index`` of a compact tensor as float32 in [0, 1], minus ``mean``."""
        part = torch.from_numpy(compact[index].astype(np.float32, copy=False))
        if scale != 1.0:
            part = part.mul_(float(scale))
        return part if mean is None else part.sub_(mean)

    @classmethod
    def _mean(cls, torch, compact, scale):
        total = torch.zeros((1,) + compact.shape[1:], dtype=torch.float64)
        for start in range(0, len(compact), 1024):
            part = cls._batch(torch, compact, scale, slice(start, start + 1024))
            total += part.sum(dim=0, keepdim=True, dtype=torch.float64)
        return (total / len(compact)).float()

    def _fit(self, images):
        torch = _import_torch()
        size = int(self.image_size)
        if size < 8 or size % 8:
            raise ValueError(f"image_size must be a positive multiple of 8, got {size}")
        if len(tuple(self.channels)) != 3:
            raise ValueError(f"channels must give 3 layer widths, got {self.channels!r}")
        seed = self._rng_seed()
        with _reproducible(torch, seed, self._threads()):
            x, scale = self._prepare(torch, images)
            mean = self._mean(torch, x, scale)
            encoder, decoder = build_networks(int(self.n_components), self.channels, size)
            params = list(encoder.parameters()) + list(decoder.parameters())
            opt = torch.optim.Adam(params, lr=float(self.learning_rate))
            gen = torch.Generator().manual_seed(seed)
            bs = max(1, int(self.batch_size))
            self.loss_curve_ = []
            for _ in progress(range(int(self.epochs)), desc="autoencoder epochs", unit="epoch"):
                order = torch.randperm(len(x), generator=gen).numpy()
                total = 0.0
                for start in range(0, len(x), bs):
                    batch = self._batch(torch, x, scale, order[start:start + bs], mean)
                    opt.zero_grad(set_to_none=True)
                    loss = torch.nn.functional.mse_loss(decoder(encoder(batch)), batch)
                    loss.backward()
                    opt.step()
                    total += loss.detach().item() * len(batch)
                self.loss_curve_.append(total / len(x))
        encoder.eval()
        decoder.eval()
        self.encoder_, self.decoder_ = encoder, decoder
        self.mean_ = mean[0].numpy().copy()
        return self

    def _transform(self, images):
        torch = _import_torch()
        with _reproducible(torch, 0, self._threads()), torch.no_grad():
            x, scale = self._prepare(torch, images)
            mean = torch.from_numpy(self.mean_)[None]
            return torch.cat([self.encoder_(self._batch(torch, x, scale, slice(s, s + 1024),
                                                        mean))
                              for s in range(0, len(x), 1024)]).double().numpy()

    def reconstruct(self, images) -> np.ndarray:
        """Decoded images (for looking at what the bottleneck keeps).

        Returns
        -------
        ndarray of shape (n, image_size, image_size, 3), uint8
        """
        torch = _import_torch()
        z = torch.from_numpy(self.transform(images)).float()
        with torch.no_grad():
            y = self.decoder_(z) + torch.from_numpy(self.mean_)[None]
        return (y.clamp(0, 1) * 255).round().byte().permute(0, 2, 3, 1).numpy()

    # --- state as arrays (the feature-space cache) ---------------------------------------
    def get_state(self) -> dict | None:
        """The trained networks as numpy arrays (``encoder.<param>``, ``decoder.<param>``),
        the mean image, the image shape and the loss curve, for the feature-space cache
        (:mod:`toolkit.features.state`); None before ``fit``."""
        if not self.__sklearn_is_fitted__():
            return None
        state = {"mean_": np.asarray(self.mean_), "image_shape_": tuple(self.image_shape_),
                 "loss_curve_": [float(v) for v in self.loss_curve_]}
        for part, net in (("encoder", self.encoder_), ("decoder", self.decoder_)):
            for k, v in net.state_dict().items():
                state[f"{part}.{k}"] = v.detach().cpu().numpy().copy()
        return state

    def set_state(self, state: dict) -> "AutoencoderFeatures":
        """Rebuild the networks of this fresh instance from what :meth:`get_state` gave."""
        torch = _import_torch()
        self.encoder_, self.decoder_ = build_networks(int(self.n_components), self.channels,
                                                      int(self.image_size))
        for part, net in (("encoder", self.encoder_), ("decoder", self.decoder_)):
            weights = {k[len(part) + 1:]: torch.from_numpy(np.array(v))
                       for k, v in state.items() if k.startswith(part + ".")}
            net.load_state_dict(weights)  # strict: a missing or extra tensor raises
            net.eval()
        self.mean_ = np.asarray(state["mean_"], np.float32).copy()
        self.image_shape_ = tuple(int(v) for v in state["image_shape_"])
        self.loss_curve_ = [float(v) for v in state.get("loss_curve_", [])]
        return self

    # --- weights ----------------------------------------------------------------------
    def save_weights(self, path) -> None:
        """Write the trained networks with ``torch.save`` (loadable with ``weights_only``).

        The file holds only tensors, strings and numbers: the state dicts, the mean image,
        the image shape and the hyperparameters as JSON.
        """
        torch = _import_torch()
        self._check_fitted()
        blob = {
            "format": WEIGHTS_FORMAT, "plugin": self.name, "version": self.version,
            "params": json.dumps(self.get_params(deep=False), default=list),
            "image_shape": list(self.image_shape_),
            "mean": torch.from_numpy(self.mean_),
            "encoder": self.encoder_.state_dict(), "decoder": self.decoder_.state_dict(),
            "loss_curve": list(self.loss_curve_),
        }
        with atomic_path(path, suffix=".pt.tmp") as tmp:
            torch.save(blob, tmp)

    @classmethod
    def load_weights(cls, path) -> "AutoencoderFeatures":
        """A fitted extractor from a file written by :meth:`save_weights`.

        Uses ``torch.load(weights_only=True)``: nothing in the file is executed.
        """
        torch = _import_torch()
        blob = torch.load(path, weights_only=True)
        if not isinstance(blob, dict) or blob.get("plugin") != cls.name:
            raise PluginError(f"{path}: not an autoencoder weights file written by "
                              "AutoencoderFeatures.save_weights")
        if blob.get("format") != WEIGHTS_FORMAT:
            raise PluginError(f"{path}: weights format {blob.get('format')}, this version "
                              f"reads {WEIGHTS_FORMAT}; refit and save again")
        params = json.loads(blob["params"])
        params["channels"] = tuple(params["channels"])
        self = cls(**params)
        self.encoder_, self.decoder_ = build_networks(int(self.n_components), self.channels,
                                                      int(self.image_size))
        self.encoder_.load_state_dict(blob["encoder"])
        self.decoder_.load_state_dict(blob["decoder"])
        self.encoder_.eval()
        self.decoder_.eval()
        self.mean_ = blob["mean"].numpy().copy()
        self.image_shape_ = tuple(int(v) for v in blob["image_shape"])
        self.loss_curve_ = list(blob["loss_curve"])
        return self
