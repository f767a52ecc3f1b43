# The retriever: gRPC queries on 50051, REST registration on 8080. Build from the repo root.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY src ./src
COPY data ./data
RUN pip install --no-cache-dir -c constraints.txt '.[services]'
ENV RACON_RETRIEVER_HOST=0.0.0.0 \
    RACON_RETRIEVER_STORE_DIR=/var/lib/racon/store \
    RACON_DB_PATH=/app/data/databases
EXPOSE 50051 8080
HEALTHCHECK --interval=10s --timeout=3s CMD python -c "import urllib.request as u; u.urlopen('http://127.0.0.1:8080/readyz', timeout=2)"
CMD ["racon", "retriever", "serve"]
