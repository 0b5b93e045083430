"""Speech generation: replies from an OpenAI-compatible chat endpoint (or a template), and the LLM-only addressee
baseline of the paper, for comparisons."""
