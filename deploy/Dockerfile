# pwmp edge agent image. Build from the repository root:
#   docker build -f deploy/Dockerfile -t pwmp-agent .
# Run (config, certificates and models mounted read-only):
#   docker run --rm -v /etc/pwmp:/etc/pwmp:ro -v /var/lib/pwmp/models:/var/lib/pwmp/models:ro \
#       pwmp-agent --config /etc/pwmp/agent.toml
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1

RUN useradd --system --uid 10001 --home-dir /var/lib/pwmp --create-home \
        --shell /usr/sbin/nologin pwmp

WORKDIR /opt/pwmp
COPY pyproject.toml README.md ./
COPY models ./models
COPY agent ./agent
RUN pip install . && rm -rf /root/.cache
COPY deploy/agent.toml /etc/pwmp/agent.toml

USER pwmp
ENTRYPOINT ["pwmp", "agent"]
CMD ["--config", "/etc/pwmp/agent.toml"]
