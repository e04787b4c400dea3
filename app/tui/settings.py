"""The apps' settings in one pydantic-settings class: EXO_SESSION_* variables, then the options.

`make_patient_app` / `make_therapist_app` take one of these, so tests give settings directly
and the command line builds one from its options (an option given beats the variable).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The highest --speed: a 10-minute session in 6 s is as lively as a demo needs.
MAX_SPEED = 100.0


class AppSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="EXO_SESSION_", extra="ignore")

    db: str | None = Field(None, description="database URL (default: SQLite in the user data folder)")
    rig: Literal["sim"] = Field("sim", description="the rig: sim (the simulated finger)")
    patient: str | None = Field(None, description="the patient's ID (default: the only patient, or the demo patient)")
    demo: bool = Field(False, description="seed demo data if the patient has none")
    speed: float = Field(1.0, gt=0, le=MAX_SPEED, description="simulation only: session time per wall-clock second")
    finger: Literal["typical", "stiff", "contracture", "spastic"] = Field("typical", description="the simulated finger")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the simulated finger (as `exo-session run --seed`)")
    faults: list[str] = Field([], description="simulation only: faults to inject, KIND@SECONDS[:CHANNEL]")
    clinician: str | None = Field(None, description="therapist app: the clinician's ID at the login")
    timezone: str = Field("UTC", description="therapist app: the default time zone of a new schedule")
    idle_lock_min: float = Field(
        10.0, gt=0, le=24 * 60, description="therapist app: minutes without a key or mouse event before it logs out"
    )
    server_url: str | None = Field(
        None, description="therapist app: the clinic server's address as home devices reach it (shown with a code)"
    )

    @field_validator("server_url")
    @classmethod
    def _server_url_is_one(cls, url: str | None) -> str | None:
        from app.server.addresses import server_url_problem  # no HTTP library: cheap to import

        if url is None:
            return None
        problem = server_url_problem(url)
        if problem:
            raise ValueError(problem)
        return url.rstrip("/")

    @field_validator("faults")
    @classmethod
    def _faults_parse(cls, faults: list[str]) -> list[str]:
        from exo_driver.sim.faults import FaultSpecError, parse_fault

        for spec in faults:
            try:
                parse_fault(spec)
            except FaultSpecError as error:
                raise ValueError(str(error)) from None
        return faults
