"""The app's answer to a client mistake: a 4xx JSON ``{"error": {"field", "message"}}`` naming the field."""

from __future__ import annotations

from fastapi.responses import JSONResponse


class ApiError(Exception):
    """A 4xx answer naming the field at fault."""

    def __init__(self, status: int, field: str, message: str, headers: dict[str, str] | None = None):
        super().__init__(f"{field}: {message}")
        self.status, self.field, self.message, self.headers = status, field, message, headers


def error_response(status: int, field: str, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": {"field": field, "message": message}}, status_code=status, headers=headers)
