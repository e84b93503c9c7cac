# ispace in a container: `docker build -f deploy/Dockerfile -t ispace .` from the repository,
# then
#   docker run -d -p 8080:8080 -v ispace-data:/var/lib/ispace -e ISPACE_TOKEN=... ispace
# The server listens on all interfaces inside the container, so it needs a token (it refuses
# to start without one). Settings: ISPACE_* variables, or a file mounted at
# /etc/ispace/ispace.toml (see deploy/ispace.toml).

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
# Only the server binary; the default features need no system library.
RUN cargo build --release --locked -p ispace \
    && strip target/release/ispace \
    && cp target/release/ispace /usr/local/bin/ispace

FROM debian:bookworm-slim
# curl for the health check; ca-certificates for RTSP or HTTP cameras behind TLS proxies.
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/ispace --shell /usr/sbin/nologin ispace \
    && mkdir -p /var/lib/ispace /etc/ispace \
    && chown ispace:ispace /var/lib/ispace
COPY --from=build /usr/local/bin/ispace /usr/local/bin/ispace
COPY deploy/ispace.toml /etc/ispace/ispace.toml
USER ispace
ENV ISPACE_CONFIG=/etc/ispace/ispace.toml \
    ISPACE_BIND=0.0.0.0:8080 \
    ISPACE_DATA=/var/lib/ispace \
    ISPACE_LOG_FORMAT=json
VOLUME ["/var/lib/ispace"]
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/api/v1/health || exit 1
# SIGTERM (docker stop) stops it cleanly: the event streams end, requests in flight get 10 s,
# a job interrupted mid-run is run again by the next start.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/ispace"]
CMD ["serve"]
