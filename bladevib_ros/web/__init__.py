"""Local web pages of the command-line tools (stdlib http.server, static pages as package data)."""
