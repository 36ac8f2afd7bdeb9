# The nodswarm binary in a small image, for deploy/kubernetes: every role is a subcommand
# (`world`, `monitor`, `agent`). Build from the repository's root:
#   docker build -f deploy/Dockerfile -t nodswarm:latest .
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p nodswarm

FROM debian:bookworm-slim
COPY --from=build /src/target/release/nodswarm /usr/local/bin/nodswarm
USER 65534:65534
ENTRYPOINT ["/usr/local/bin/nodswarm"]
