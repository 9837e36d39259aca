"""The aiohttp edge/origin server. Never imports JAX or the offline pipeline."""
