# Build: the Rust toolchain CI uses, the same build script as CI.
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock openapi.yaml ./
COPY .ci/build-release .ci/build-release
COPY src src
COPY benches benches
RUN .ci/build-release

# Run: slim Debian, a non-root user, the registry as a volume seeded with the demo model.
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin handover \
    && mkdir -p /models \
    && chown handover /models
COPY --from=build /src/target/release/handover /usr/local/bin/handover
COPY --chown=10001 models/demo.model.json /models/demo.model.json
# A fixed mmap threshold returns the transient n x n build buffers of a loaded model to the
# system (glibc's adaptive threshold keeps them: ~3x the estimate resident; SECURITY.md).
ENV HANDOVER_ADDR=0.0.0.0:8080 \
    HANDOVER_MODELS_DIR=/models \
    HANDOVER_LOG=info \
    MALLOC_MMAP_THRESHOLD_=131072
USER 10001
VOLUME ["/models"]
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["handover", "health"]
ENTRYPOINT ["handover"]
CMD ["serve"]
