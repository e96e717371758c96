"""The services: one package each; they talk only over the bus."""
