"""The floclab web service."""
