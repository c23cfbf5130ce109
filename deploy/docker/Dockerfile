# syntax=docker/dockerfile:1
# shearfarm image: both programs (shearfarm-coordinator, shearfarm-worker) on Debian slim.
# Build from the repository root:
#   docker build -f deploy/docker/Dockerfile -t shearfarm:0.1.0 .
# Run:  docker run --rm shearfarm:0.1.0 shearfarm-coordinator --help

# --- builder: the workspace in release mode. protoc comes from a crate (protoc-bin-vendored);
# cfitsio is built from the source bundled in fitsio-sys with autotools and gcc, which the
# rust:bookworm image (buildpack-deps) already has, as it has zlib.
FROM rust:1.95-bookworm AS builder
WORKDIR /src
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p shearfarm-coordinator -p shearfarm-worker \
    && install -D -m 0755 target/release/shearfarm-coordinator /out/shearfarm-coordinator \
    && install -D -m 0755 target/release/shearfarm-worker /out/shearfarm-worker

# --- runtime
FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends tini ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 shearfarm \
    && useradd --system --uid 10001 --gid shearfarm --home-dir /var/lib/shearfarm --shell /usr/sbin/nologin shearfarm \
    && install -d -o shearfarm -g shearfarm -m 0750 /var/lib/shearfarm
COPY --from=builder /out/shearfarm-coordinator /out/shearfarm-worker /usr/local/bin/
USER 10001:10001
WORKDIR /var/lib/shearfarm
VOLUME ["/var/lib/shearfarm"]
EXPOSE 50051 9090
# Both programs drain on SIGTERM (the coordinator: NOT_SERVING, finish in-flight uploads, flush
# the state; a worker: stop leasing, finish or hand back its job, exit 0). tini as PID 1
# forwards signals and reaps; `docker run --init` is then unnecessary.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["shearfarm-coordinator", "--help"]
# Meaningful for a coordinator container (a worker container overrides or disables it).
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
    CMD ["shearfarm-coordinator", "health", "--addr", "http://127.0.0.1:50051"]
