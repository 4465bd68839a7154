"""Exports the bundled detector's torch network to the ONNX graph onnxruntime runs.

    python tools/export_ssdlite_onnx.py [--out mcaptools/detect/weights/ssdlite_person.onnx]

Needs onnx and onnxscript (`pip install onnx onnxscript`; never dependencies of mcaptools).
`ssdlite_torch.SSDLiteNet` is the source of truth: it is exported with torch.onnx's dynamo
exporter (opset 18+, batch dimension dynamic), and every tensor of the graph that is a tensor
of the weights file becomes external data pointing at its bytes in
`ssdlite_person.safetensors` (checked byte for byte), so the weights ship once. What the
exporter computed (the nine stride-2 kernels padded for TF 'SAME' padding, shape constants)
stays inside the graph (0.19 MB in all). The exporter's stack traces (paths of this checkout) are
dropped, so the file is the same from any clone with the same torch. tests/test_engines.py
holds onnxruntime's boxes and scores to torch's within 1e-4 on real images.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from mcaptools.detect.ssdlite import GRAPH, ONNX_PATH, WEIGHTS_PATH
from mcaptools.detect.ssdlite_torch import load_net, state_keys

INPUT, OUTPUTS = "image", ["encodings", "logits"]


def safetensors_offsets(path: Path) -> dict[str, tuple[int, int]]:
    """Tensor name -> (byte offset in the file, byte length)."""
    raw = path.read_bytes()
    (header_len,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + header_len])
    header.pop("__metadata__", None)
    base = 8 + header_len
    return {
        name: (base + entry["data_offsets"][0], entry["data_offsets"][1] - entry["data_offsets"][0])
        for name, entry in header.items()
    }


def export(weights: Path, out: Path) -> int:
    """Writes the graph to `out` (beside `weights`); returns how many tensors point into it."""
    if out.parent.resolve() != weights.parent.resolve():
        raise SystemExit(f"{out}: must lie beside {weights} (external data paths are relative)")
    net, _ = load_net(weights)
    side = GRAPH.input_side
    example = torch.zeros(2, 3, side, side)
    batch = torch.export.Dim("batch", min=1, max=1024)
    program = torch.onnx.export(
        net,
        (example,),
        dynamo=True,
        dynamic_shapes=({0: batch},),
        input_names=[INPUT],
        output_names=OUTPUTS,
        optimize=True,
    )
    assert program is not None
    with tempfile.TemporaryDirectory() as tmp:
        exported = Path(tmp) / "net.onnx"
        program.save(str(exported))
        model = onnx.load(str(exported))
    names = state_keys(net)
    offsets = safetensors_offsets(weights)
    raw = weights.read_bytes()
    external = 0
    for tensor in model.graph.initializer:
        if tensor.name not in names:
            continue
        offset, length = offsets[names[tensor.name]]
        value = np.ascontiguousarray(numpy_helper.to_array(tensor), np.float32)
        if value.tobytes() != raw[offset : offset + length]:
            raise SystemExit(f"{tensor.name}: the exported tensor differs from the weights file")
        tensor.ClearField("raw_data")
        tensor.data_location = onnx.TensorProto.EXTERNAL
        del tensor.external_data[:]
        for key, val in (("location", weights.name), ("offset", offset), ("length", length)):
            entry = tensor.external_data.add()
            entry.key, entry.value = key, str(val)
        external += 1
    for node in model.graph.node:  # the exporter's stack traces name this checkout's paths
        node.doc_string = ""
        del node.metadata_props[:]
    del model.metadata_props[:]
    model.producer_name = "mcaptools tools/export_ssdlite_onnx.py"
    model.doc_string = (
        "SSDLite-MobileNetV2 person detector (mcaptools.detect.ssdlite_torch.SSDLiteNet); "
        f"input {INPUT} (B, 3, {side}, {side}) float32 in [-1, 1]; outputs box encodings "
        "(B, 1917, 4) and logits (B, 1917, 2); tensors in ssdlite_person.safetensors"
    )
    onnx.save(model, str(out))
    return external


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, default=WEIGHTS_PATH)
    parser.add_argument("--out", type=Path, default=ONNX_PATH)
    args = parser.parse_args(argv)
    external = export(args.weights, args.out)
    size = args.out.stat().st_size
    print(f"{args.out}: {size / 1e6:.2f} MB, {external} tensors in {args.weights.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
