# syntax=docker/dockerfile:1
# The hwr image: one binary, `hwr`, with a subcommand per role (replay-server, learner, actor,
# evaluate). Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t hwr:dev .
#
# libtorch comes from the same PyPI wheel as on a developer's machine (torch==2.13.0, installed
# by scripts/setup-libtorch), so the image runs exactly what the tests ran. The wheel's CUDA
# runtime comes along: libtorch_cpu.so itself needs libcudart/libcupti, and it lets the same image
# use a GPU where the node has one.

ARG RUST_VERSION=1.95
ARG DEBIAN_RELEASE=bookworm

FROM rust:${RUST_VERSION}-${DEBIAN_RELEASE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# libtorch first, in its own layer: it changes only when the script (the torch version) does.
ENV HWR_CACHE=/opt/hwr-cache
COPY scripts/setup-libtorch scripts/setup-libtorch
RUN scripts/setup-libtorch
COPY . .
# The build cache and the registry persist across builds (BuildKit cache mounts); the binary is
# copied out of the cached target/.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target,sharing=locked \
    scripts/setup-libtorch \
 && cargo build --release --bin hwr \
 && install -D target/release/hwr /out/hwr \
 && site=$(dirname "$(readlink -f .libtorch)") \
 && mkdir -p /out/torch/torch \
 && cp -a "$site/torch/lib" /out/torch/torch/lib \
 && cp -a "$site/nvidia" /out/torch/nvidia

FROM debian:${DEBIAN_RELEASE}-slim AS runtime
# libtorch's own lib/ (libtorch_cpu, c10, gomp) and, beside it as in the wheel, nvidia/, which
# libtorch_cpu.so finds through its RPATH ($ORIGIN/../../nvidia/...).
COPY --from=build /out/torch /opt/torch
COPY --from=build /out/hwr /usr/local/bin/hwr
# The shipped CAE and the experiment configs; `[cae] weights = "assets/cae.safetensors"` is
# relative to the working directory.
COPY --from=build /src/assets /opt/hwr/assets
COPY --from=build /src/configs /opt/hwr/configs
WORKDIR /opt/hwr
# The binary's baked-in rpath points into a checkout; in the image the loader looks here. The
# ldd check below fails the build, not the pod, if a library is missing.
ENV LD_LIBRARY_PATH=/opt/torch/torch/lib
RUN groupadd --system --gid 10001 hwr \
 && useradd --system --uid 10001 --gid hwr --home-dir /nonexistent --shell /usr/sbin/nologin hwr \
 && mkdir -p /data/checkpoints \
 && chown hwr:hwr /data/checkpoints \
 && ldd /usr/local/bin/hwr | (! grep "not found") \
 && hwr --version
USER 10001:10001
# replay-server 50051, learner 50052, plaintext health-only port for probes 8081
EXPOSE 50051 50052 8081
ENTRYPOINT ["hwr"]
CMD ["--help"]
