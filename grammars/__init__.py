"""The .mdp grammar, shipped as package data (grammars/mdp.lark)."""
