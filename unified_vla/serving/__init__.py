"""Serving a trained policy to robots: openpi's websocket protocol (``uvla serve``) and its client."""
