# syntax=docker/dockerfile:1
#
# Build from the repository root:
#   docker build -f deploy/Dockerfile -t action-priors .
# See deploy/README.md for running it.

# --- build: the release binary, exactly the locked dependencies ------------
FROM rust:1.95-bookworm AS builder
WORKDIR /src
COPY . .
# Cache mounts keep the registry and target directory between builds; the
# binary is copied out because the target mount does not outlive the step.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin action-priors \
    && install -m 0755 target/release/action-priors /usr/local/bin/action-priors

# --- runtime: the binary alone, as a fixed non-root user -------------------
FROM debian:bookworm-slim AS runtime
# A fixed UID/GID, so that volume ownership (and Kubernetes' fsGroup) match
# across image rebuilds.
RUN groupadd --system --gid 10001 action-priors \
    && useradd --system --uid 10001 --gid 10001 --no-create-home \
       --home-dir /var/lib/action-priors --shell /usr/sbin/nologin action-priors \
    && install -d -o 10001 -g 10001 -m 0750 /var/lib/action-priors
COPY --from=builder /usr/local/bin/action-priors /usr/local/bin/action-priors
USER 10001:10001
VOLUME /var/lib/action-priors
# The store is chosen per deployment, --data-dir or --database-url (exactly
# one), so the environment names neither: the default command names the
# volume.
ENV ACTION_PRIORS_LISTEN=0.0.0.0:50051 \
    ACTION_PRIORS_LOG_FORMAT=json
# 50051: gRPC (the API, grpc.health.v1, reflection); 9090: metrics.
EXPOSE 50051 9090
# The image ships no gRPC health probe binary; Kubernetes probes the
# grpc.health.v1 service natively (deploy/kubernetes/statefulset.yaml), and
# plain Docker users can run grpc_health_probe or grpcurl from outside.
HEALTHCHECK NONE
# The server exits on SIGTERM after finishing in-flight calls.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/action-priors"]
CMD ["serve", "--data-dir=/var/lib/action-priors"]
