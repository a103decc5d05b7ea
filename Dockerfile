# syntax=docker/dockerfile:1
# crashfit service image: dependencies are built in their own cached layer (cargo-chef), the
# binary with --locked, and the runtime image runs it as an unprivileged user.
#
#   docker build -t crashfit .
#   docker run --rm -p 8080:8080 -v crashfit-data:/data -e CRASHFIT_TOKEN="$(openssl rand -hex 16)" crashfit
#
# Set a token: the image listens on all interfaces. Without one the server warns at startup and
# answers only requests whose Host is a loopback name (http://localhost:8080 through -p) or one
# listed in CRASHFIT_ALLOWED_HOSTS.

ARG RUST_VERSION=1.95

FROM rust:${RUST_VERSION}-slim-bookworm AS chef
RUN cargo install cargo-chef --locked --version 0.1.78
WORKDIR /app

FROM chef AS planner
COPY . .
RUN cargo chef prepare --recipe-path recipe.json

FROM chef AS builder
COPY --from=planner /app/recipe.json recipe.json
# Dependencies only (the bundled SQLite is most of the time): rebuilt when Cargo.lock changes.
RUN cargo chef cook --release --locked --recipe-path recipe.json --bin crashfit
COPY . .
# No debug info in release builds (Cargo.toml); strip the symbols too: the image ships the binary
# only (about 11 MB instead of 13 MB with symbols, 79 MB with the old line tables).
RUN cargo build --release --locked --bin crashfit && strip target/release/crashfit

FROM debian:bookworm-slim AS runtime
RUN groupadd --system --gid 10001 crashfit \
    && useradd --system --uid 10001 --gid crashfit --home-dir /data --shell /usr/sbin/nologin crashfit \
    && mkdir -p /data \
    && chown crashfit:crashfit /data
COPY --from=builder /app/target/release/crashfit /usr/local/bin/crashfit
USER crashfit:crashfit
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8080
ENV RUST_LOG=info
# No curl in the image: the binary checks itself (GET /healthz, exit 0 on 200).
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD ["crashfit", "healthcheck", "--addr", "127.0.0.1:8080"]
# SIGTERM: stop accepting, cancel fits and persist their best so far, exit within 5 s.
STOPSIGNAL SIGTERM
ENTRYPOINT ["crashfit"]
# Inside a container the service must listen on all interfaces to be reachable through -p.
CMD ["serve", "--addr", "0.0.0.0:8080", "--data-dir", "/data", "--log-format", "json"]
