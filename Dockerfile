# The README's steps, in a container: ./dev setup, then ./dev run.
FROM python:3.11-slim
# g++: torch.compile builds the service's step in C++ (without it, serve warns and flies eagerly)
RUN apt-get update && apt-get install -y --no-install-recommends git g++ && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY . .
# PyPI's plain torch==2.13.0 is a multi-GB CUDA build; the CPU wheel lives on PyTorch's index
ENV PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu
RUN ./dev setup
EXPOSE 8000 8080
# Inside a container the service must listen beyond loopback for the published ports to reach it.
CMD ["./dev", "run", "--host", "0.0.0.0"]
