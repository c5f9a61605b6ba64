"""Build hook: generate the gRPC stubs of ``proto/offdyn/planner/v1/planner.proto`` with
grpcio-tools into the package (``offdyn_client/_proto/``) while building. Nothing generated is
committed or edited by hand.

The proto is compiled under the virtual path ``offdyn_client/_proto/planner.proto`` so that the
generated modules import each other as ``offdyn_client._proto``; the protobuf package (and so
the wire names, e.g. ``offdyn.planner.v1.Planner``) is the proto's own.
"""

import os
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO = os.path.join(HERE, "..", "..", "proto", "offdyn", "planner", "v1", "planner.proto")
VIRTUAL = "offdyn_client/_proto/planner.proto"


def generate(out_root):
    from grpc_tools import protoc  # build requirement (pyproject.toml)

    if not os.path.isfile(PROTO):
        raise SystemExit(
            f"offdyn-client: {PROTO} not found; build the package from the offdyn repository "
            "(pip install ./clients/python)"
        )
    stage = os.path.join(out_root, ".offdyn_proto_stage")
    os.makedirs(os.path.join(stage, "offdyn_client", "_proto"), exist_ok=True)
    shutil.copyfile(PROTO, os.path.join(stage, VIRTUAL))
    include = os.path.join(os.path.dirname(protoc.__file__), "_proto")
    rc = protoc.main(
        [
            "grpc_tools.protoc",
            f"-I{stage}",
            f"-I{include}",
            f"--python_out={out_root}",
            f"--pyi_out={out_root}",
            f"--grpc_python_out={out_root}",
            VIRTUAL,
        ]
    )
    shutil.rmtree(stage, ignore_errors=True)
    if rc != 0:
        raise SystemExit(f"offdyn-client: protoc failed on {PROTO} ({rc})")
    init = os.path.join(out_root, "offdyn_client", "_proto", "__init__.py")
    with open(init, "w") as f:
        f.write('"""Stubs generated from proto/offdyn/planner/v1/planner.proto at build time."""\n')


class BuildPyWithProto(build_py):
    def run(self):
        super().run()
        generate(self.build_lib)


setup(cmdclass={"build_py": BuildPyWithProto})
