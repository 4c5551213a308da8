# The compose file's gRPC load balancer: Debian's nginx-light (http_v2 + grpc) running
# deploy/nginx.conf.template, rendered at start from the environment:
#   WALKGEN_UPSTREAM_HOSTS  comma-separated replica HOST:PORT list (required)
#   NGINX_LISTEN            default 0.0.0.0:50051
#   NGINX_WORKERS           default auto
# Build context: deploy/.
FROM debian:bookworm-slim
RUN apt-get update -qq \
 && apt-get install -y -qq --no-install-recommends nginx-light \
 && rm -rf /var/lib/apt/lists/*
COPY nginx.conf.template render-nginx-conf.sh /etc/walkgen-lb/
ENV NGINX_LISTEN=0.0.0.0:50051 \
    NGINX_STATE_DIR=/tmp/nginx \
    NGINX_WORKERS=auto
# Unprivileged: the listen port is above 1024 and all state lives in NGINX_STATE_DIR.
USER www-data
EXPOSE 50051
# SIGQUIT: graceful shutdown (finish in-flight streams, then exit).
STOPSIGNAL SIGQUIT
CMD ["/bin/sh", "-c", "mkdir -p \"$NGINX_STATE_DIR\" && /etc/walkgen-lb/render-nginx-conf.sh > \"$NGINX_STATE_DIR/nginx.conf\" && exec nginx -p \"$NGINX_STATE_DIR\" -c \"$NGINX_STATE_DIR/nginx.conf\" -e stderr"]
