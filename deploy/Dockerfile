# syntax=docker/dockerfile:1.7
#
# The offdyn container image: the planning service (`offdyn-server`, the entry point), the client
# (`offdyn-client`) and the offline pipeline (`offdyn`, used by the experiment Job), with
# libmujoco 3.17.0, the HDF5 runtime and the model bundles.
#
# Build from the repository root (the context must be the root, the Dockerfile is here):
#
#   docker build -f deploy/Dockerfile -t offdyn:dev .
#
# BuildKit reads deploy/Dockerfile.dockerignore for this Dockerfile on its own. Only linux/amd64:
# the rpath that lets the binaries find libmujoco is set for x86_64 in .cargo/config.toml.
#
# Build arguments:
#   MODEL_DIR   folder of the build context searched for model bundles (every directory holding a
#               manifest.json); each is copied to /opt/offdyn/models/<path below MODEL_DIR> and
#               named in the image's default config /etc/offdyn/models.json (deploy/collect-bundles.sh).
#   RELEASE_DEBUG  debug info kept in the release binaries (cargo's profile.release.debug).

############################ build stage ############################
FROM rust:1.95-bookworm AS build

# python3-pip: scripts/setup-mujoco.sh fetches libmujoco from the PyPI mujoco==3.17.0 wheel.
# scripts/setup.sh installs libhdf5-dev and pkg-config itself when they are missing.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends python3-pip \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /src

# Set-up first, in its own layer, so that code changes do not fetch MuJoCo again.
COPY scripts/ scripts/
RUN scripts/setup.sh

COPY . .

ARG RELEASE_DEBUG=line-tables-only
ENV CARGO_PROFILE_RELEASE_DEBUG=${RELEASE_DEBUG}

# The runtime tree is assembled under /out/opt/offdyn: bin/ next to lib/, so the binaries'
# rpath $ORIGIN/../lib finds libmujoco.so.3.17.0 with no LD_LIBRARY_PATH.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/usr/local/cargo/git \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p offdyn-server -p offdyn-client -p offdyn \
 && install -d /out/opt/offdyn/bin /out/opt/offdyn/lib \
 && install -m 0755 target/release/offdyn-server target/release/offdyn-client target/release/offdyn \
      /out/opt/offdyn/bin/ \
 && install -m 0644 third_party/mujoco/lib/libmujoco.so.3.17.0 /out/opt/offdyn/lib/ \
 && ! ldd /out/opt/offdyn/bin/* | grep -F 'not found'

# Model bundles, and a default server config {"models": {NAME: DIR}} naming each bundle by its
# folder name.
ARG MODEL_DIR=models
RUN deploy/collect-bundles.sh "$MODEL_DIR" /out/opt/offdyn/models /out/etc/offdyn/models.json \
      /opt/offdyn/models

############################ runtime stage ############################
FROM debian:bookworm-slim AS runtime

# libhdf5-103-1: HDF5 1.10 runtime (libhdf5_serial.so.103), needed by the dataset code.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libhdf5-103-1 \
 && rm -rf /var/lib/apt/lists/* \
 && groupadd --system --gid 10001 offdyn \
 && useradd --system --uid 10001 --gid 10001 --home-dir /nonexistent --no-create-home \
      --shell /usr/sbin/nologin offdyn

COPY --from=build /out/opt/offdyn/ /opt/offdyn/
COPY --from=build /out/etc/offdyn/models.json /etc/offdyn/models.json

# Fail the build here, not in the cluster, when a shared library is missing at run time.
RUN ! ldd /opt/offdyn/bin/* | grep -F 'not found' \
 && /opt/offdyn/bin/offdyn-server --help >/dev/null

ENV PATH=/opt/offdyn/bin:$PATH
WORKDIR /tmp
USER 10001:10001

# 50051: gRPC (Planner, grpc.health.v1, reflection). 9090: HTTP /metrics, /live, /ready.
EXPOSE 50051 9090

ENTRYPOINT ["/opt/offdyn/bin/offdyn-server"]
# A container has its own network namespace and ports are published explicitly, so the image
# listens on all its interfaces; outside a container the server's default stays loopback.
CMD ["--listen=0.0.0.0:50051", "--metrics-listen=0.0.0.0:9090", "--config=/etc/offdyn/models.json", "--log-format=json"]
