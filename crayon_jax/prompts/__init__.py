"""Crayon visual prompts: drawing, texts, extraction (PROTOCOL.md §6)."""
