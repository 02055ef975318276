// An 8-bit gray PNG of one byte per pixel: how the editor saves a class map (each pixel its class
// id, 0 background; crossview/classes.py). A canvas encodes only RGBA, which the server reads as a
// colour PNG (refused in a rig of classes without a labelmap.txt naming its colours), so the bytes
// are written here: the signature, IHDR (bit depth 8, colour type 0), one IDAT (each row filter 0,
// the whole compressed by CompressionStream("deflate"), which is zlib's format, RFC 1950) and IEND.

const CRC_TABLE = (() => {
  const table = new Uint32Array(256);
  for (let n = 0; n < 256; n++) {
    let c = n;
    for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
    table[n] = c >>> 0;
  }
  return table;
})();

function crc32(bytes) {
  let c = 0xffffffff;
  for (let i = 0; i < bytes.length; i++) c = CRC_TABLE[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

// length, type, data, CRC of type and data (PNG spec section 5.3).
function chunk(type, data) {
  const out = new Uint8Array(12 + data.length);
  const view = new DataView(out.buffer);
  view.setUint32(0, data.length);
  for (let i = 0; i < 4; i++) out[4 + i] = type.charCodeAt(i);
  out.set(data, 8);
  view.setUint32(8 + data.length, crc32(out.subarray(4, 8 + data.length)));
  return out;
}

async function zlib(bytes) {
  const stream = new Blob([bytes]).stream().pipeThrough(new CompressionStream("deflate"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}

// `pixels`: a Uint8Array of w x h values, row-major. Resolves to an image/png Blob.
export async function grayPng(pixels, w, h) {
  if (pixels.length !== w * h) throw new Error(`${pixels.length} values for a ${w}x${h} image`);
  const header = new Uint8Array(13);
  const view = new DataView(header.buffer);
  view.setUint32(0, w);
  view.setUint32(4, h);
  header[8] = 8;   // bit depth
  header[9] = 0;   // colour type: gray; compression, filter and interlace methods 0
  const raw = new Uint8Array(h * (w + 1));
  for (let y = 0; y < h; y++) raw.set(pixels.subarray(y * w, (y + 1) * w), y * (w + 1) + 1);  // filter byte 0: none
  const signature = new Uint8Array([137, 80, 78, 71, 13, 10, 26, 10]);
  return new Blob([signature, chunk("IHDR", header), chunk("IDAT", await zlib(raw)), chunk("IEND", new Uint8Array(0))],
    { type: "image/png" });
}
