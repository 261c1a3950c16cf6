"""Local drawing page for crayon prompts (static page + stdlib server)."""
