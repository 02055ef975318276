"""Label Studio's brush RLE, decoded and encoded (issue 22; docs/labeling.md).

Label Studio stores a brush mask as ``value.rle``: a list of bytes, a bit stream (most
significant bit first) of thi.ng's rle-pack format over the *RGBA* pixels of the whole image,
row-major (``original_height * original_width * 4`` values, the painted pixels' alpha 255):

- 32 bits: the number of values; 5 bits: word size - 1; 4 x 4 bits: the four run-length field
  sizes - 1 (Label Studio writes word size 8 and sizes 3, 4, 8, 16);
- then records until that many values are out: 1 bit ``repeat``; 2 bits choosing a field size;
  that many bits ``n``: the record covers ``n + 1`` values; a repeat record holds one word, the
  value of all of them, a literal record holds ``n + 1`` words.

The decoder here checks the header's count against the image before it allocates anything,
refuses a record that runs past that count or a stream that ends inside a record, and never
reads a field wider than 32 bits. A pixel is painted where its alpha is nonzero (Label Studio's
editor writes 0 or 255; label-studio-converter's PNG export keeps the alpha as the mask).
tests/crossview/masks/test_labelstudio.py holds both directions equal to label-studio-converter's
``decode_rle`` / ``encode_rle`` (its brush module).
"""
from __future__ import annotations

import numpy as np

SIZES = (3, 4, 8, 16)  # the run-length field widths Label Studio writes


class _Bits:
    """A bounded MSB-first bit reader over bytes."""

    def __init__(self, data: bytes, where: str):
        self.where = where
        self.data = data + bytes(8)  # so a 32-bit read near the end reads whole bytes
        self.size = len(data) * 8
        self.pos = 0

    def read(self, width: int) -> int:
        if self.pos + width > self.size:
            raise ValueError(f"{self.where}: rle: the stream ends inside a record (bit {self.pos} of {self.size})")
        start = self.pos >> 3
        chunk = int.from_bytes(self.data[start:start + 5], "big")  # 40 bits hold any 32-bit field
        value = (chunk >> (40 - (self.pos & 7) - width)) & ((1 << width) - 1)
        self.pos += width
        return value


def rle_bytes(rle: object, where: str, *, max_bytes: int) -> bytes:
    """``value.rle`` (a list of ints 0..255) as bytes, each checked; ValueError naming ``where``."""
    if not isinstance(rle, list) or not rle:
        raise ValueError(f"{where}: rle: expected a non-empty list of bytes (0..255)")
    if len(rle) > max_bytes:
        raise ValueError(f"{where}: rle: {len(rle)} bytes, at most {max_bytes}")
    try:
        arr = np.asarray(rle, dtype=np.int64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{where}: rle: expected a list of integers 0..255") from None
    if arr.ndim != 1 or ((arr < 0) | (arr > 255)).any() or any(type(v) is not int for v in rle):
        raise ValueError(f"{where}: rle: expected a list of integers 0..255")
    return arr.astype(np.uint8).tobytes()


def decode_alpha(data: bytes, height: int, width: int, where: str) -> np.ndarray:
    """The bool (H, W) mask of a brush RLE (alpha nonzero); ValueError naming ``where`` unless the
    stream covers exactly H * W * 4 values."""
    bits = _Bits(data, where)
    count = bits.read(32)
    if count != height * width * 4:
        raise ValueError(f"{where}: rle: holds {count} values, the image's {width}x{height} RGBA pixels are "
                         f"{height * width * 4}")
    word = bits.read(5) + 1
    if word > 16:
        raise ValueError(f"{where}: rle: word size {word} bits, at most 16")
    sizes = [bits.read(4) + 1 for _ in range(4)]
    out = np.zeros(count, dtype=np.uint8 if word <= 8 else np.uint16)
    padded, size, mask = bits.data, bits.size, (1 << word) - 1
    pos, i = bits.pos, 0
    # One 48-bit window per record holds its whole head and a repeat's value (at most 1 + 2 + 16 +
    # 16 bits from any bit offset): a read per record, not per field, as records run to millions.
    while i < count:
        start = pos >> 3
        window = int.from_bytes(padded[start:start + 6], "big")
        left = 48 - (pos & 7)
        width_n = sizes[(window >> (left - 3)) & 3]
        head = 3 + width_n
        n = ((window >> (left - head)) & ((1 << width_n) - 1)) + 1
        repeat = (window >> (left - 1)) & 1
        if pos + head + (word if repeat else n * word) > size:
            raise ValueError(f"{where}: rle: the stream ends inside a record (bit {pos} of {size})")
        if i + n > count:
            raise ValueError(f"{where}: rle: a run of {n} at value {i} runs past the image's {count} values")
        if repeat or n == 1:  # a run, or a literal of one word (label-studio-converter's single values)
            out[i:i + n] = (window >> (left - head - word)) & mask
            pos += head + word
        else:
            out[i:i + n] = _words(padded, pos + head, n, word)
            pos += head + n * word
        i += n
    return out[3::4].reshape(height, width) > 0


def _words(padded: bytes, pos: int, n: int, word: int) -> np.ndarray:
    """``n`` words of ``word`` bits from bit ``pos`` (a literal record), at once."""
    first, last = pos >> 3, (pos + n * word + 7) >> 3
    stream = np.unpackbits(np.frombuffer(padded[first:last], dtype=np.uint8))
    offset = pos & 7
    chunk = stream[offset:offset + n * word].reshape(n, word).astype(np.uint32)
    return chunk @ (1 << np.arange(word - 1, -1, -1, dtype=np.uint32))


def encode_mask(mask: np.ndarray) -> list[int]:
    """Label Studio's brush RLE of a bool (H, W) mask (RGBA, every channel 0 or 255), as the list
    of bytes ``value.rle`` holds."""
    flat = np.repeat(np.asarray(mask, dtype=bool).reshape(-1), 4)
    count = flat.size
    bits = [f"{count:032b}", f"{8 - 1:05b}", "".join(f"{s - 1:04b}" for s in SIZES)]
    if count:
        change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
        starts = np.concatenate([[0], change])
        lengths = np.diff(np.concatenate([starts, [count]]))
        for start, length in zip(starts.tolist(), lengths.tolist()):
            value = "11111111" if flat[start] else "00000000"
            while length:
                n = min(length, 1 << SIZES[-1])
                index = next(k for k, s in enumerate(SIZES) if n - 1 < (1 << s))
                bits.append(f"1{index:02b}{n - 1:0{SIZES[index]}b}{value}")
                length -= n
    text = "".join(bits)
    text += "0" * (-len(text) % 8)
    return list(int(text, 2).to_bytes(len(text) // 8, "big"))
