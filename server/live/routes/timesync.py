"""``/time``: an NTP-style exchange so a remote console can estimate its clock offset."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, Field

from mmteleop.server.live.deps import PrincipalDep, StateDep

router = APIRouter(prefix="/time", tags=["time"])


class SyncRequest(BaseModel):
    """Client -> server: the client's send time."""

    t1: float = Field(allow_inf_nan=False, description="Client send time [s, client clock].")


class SyncReply(BaseModel):
    """Server -> client: the four-stamp exchange's server stamps (see mmteleop.timesync)."""

    t1: float = Field(description="The client's send time, echoed [s].")
    t2: float = Field(description="Server receive time [s, session time].")
    t3: float = Field(description="Server reply time [s, session time].")


@router.post("/sync", summary="One time-sync exchange")
async def sync(body: SyncRequest, state: StateDep, who: PrincipalDep) -> SyncReply:
    """Stamps for ``OffsetEstimator.add_stamps(t1, t2, t3, t4)`` (t4: client receive time)."""
    t2 = state.now()
    return SyncReply(t1=body.t1, t2=t2, t3=state.now())
