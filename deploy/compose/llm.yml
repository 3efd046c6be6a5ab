# LLM rewrite through the bundled Ollama service:
#   docker compose -f docker-compose.yml -f deploy/compose/llm.yml --profile llm up
# The augmentation service waits until the model is pulled; with an external
# OpenAI-compatible server (vLLM, llama.cpp, Open WebUI) set PGG_LLM_URL on the
# host instead and use the base file alone.
services:
  augmentation:
    environment:
      PGG_LLM_URL: http://ollama:11434/v1
      PGG_LLM_MODEL: ${PGG_LLM_MODEL:-qwen2.5:1.5b-instruct}
    depends_on:
      ollama:
        condition: service_healthy
      ollama-pull:
        condition: service_completed_successfully
