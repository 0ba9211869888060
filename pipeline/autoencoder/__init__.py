"""The token autoencoder (docs/autoencoder.md): what later stages and notebooks import."""

from pipeline.autoencoder.model import Autoencoder, decode_codes, load_autoencoder

__all__ = ["Autoencoder", "decode_codes", "load_autoencoder"]
