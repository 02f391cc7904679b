"""Where every message went: the states and commands sent, delivered, refused and lost."""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

from hil.logs.schema import NOT_RECEIVED_STATUSES, Run

log = logging.getLogger(__package__)  # one logger for the package: its warnings name hil.logs


@dataclass(frozen=True)
class LostMessages:
    """Messages sent and never received, per direction.

    states_sent:              plant ticks (one State each; start-up re-sends of state 0 not counted).
    states_processed:         states the controller acted on (a controller row each).
    states_skipped:           states received but passed over for a newer one (sum of ``states_skipped``).
    states_lost:              states sent while the controller was alive, never received:
                              not processed and not accounted for as skipped.
    states_unanswered_at_end: states sent after the controller's last logged activity (it
                              had stopped or died): not counted as lost.
    commands_sent:            commands the controller sent (rows with ``cmd_seq >= 0``).
    commands_received:        distinct commands in ``plant_rx`` that the plant received
                              (status not in :data:`NOT_RECEIVED_STATUSES`).
    commands_lost:            commands sent while the plant was running, never received
                              (including those a lockstep run's simulated link dropped).
    commands_after_plant_end: commands sent after the plant's last period ended.
    lost_command_seqs:        the ``cmd_seq`` of each lost command.
    """

    states_sent: int
    states_processed: int
    states_skipped: int
    states_lost: int
    states_unanswered_at_end: int
    commands_sent: int
    commands_received: int
    commands_lost: int
    commands_after_plant_end: int
    lost_command_seqs: tuple[int, ...]

    @property
    def total(self) -> int:
        """``states_lost + commands_lost``: what never arrived while both ends were running."""
        return self.states_lost + self.commands_lost

    def as_dict(self) -> dict:
        """The fields as JSON types (``lost_command_seqs`` a list), plus ``total``."""
        d = asdict(self)
        d["lost_command_seqs"] = list(self.lost_command_seqs)
        d["total"] = self.total
        return d


def lost_messages(run: Run) -> LostMessages:
    """Count states the controller never received and commands the plant never received.

    A state is lost if it was sent no later than the controller's last logged activity
    and never acted on, less those the controller reports as skipped; states sent after
    that are ``states_unanswered_at_end``. If the controller logged nothing, every state
    counts as lost, unless ``run.json`` says it died (then as unanswered). A command is
    lost if it was sent no later than the end of the plant's last period and no
    ``plant_rx`` row shows it received (a status outside :data:`NOT_RECEIVED_STATUSES`);
    later ones are ``commands_after_plant_end``.
    """
    plant, ctrl, rx = run.plant, run.controller, run.plant_rx

    if len(ctrl):
        ctrl_last_ns = max(ctrl["t_state_rx_ns"].max(), ctrl["t_compute_end_ns"].max(), ctrl["t_cmd_sent_ns"].max())
    else:  # no sign of life at all: lost if it was meant to be running, else unanswered
        ctrl_last_ns = -math.inf if _controller_died(run) else math.inf
    in_life = plant["t_state_sent_ns"] <= ctrl_last_ns
    missing = int((in_life & ~plant["state_seq"].isin(ctrl["state_seq"])).sum())
    skipped = int(ctrl["states_skipped"].sum())
    if skipped > missing:
        log.warning("%s: controller reports %d skipped states but only %d sent states are unprocessed", run.run_dir, skipped, missing)

    sent = ctrl.loc[ctrl["cmd_seq"] >= 0, ["cmd_seq", "t_cmd_sent_ns"]].drop_duplicates("cmd_seq")
    received = rx.loc[~rx["status"].isin(NOT_RECEIVED_STATUSES), "cmd_seq"].unique()
    plant_end_ns = -math.inf
    if len(plant):
        plant_end_ns = plant["t_tick_ns"].max() + (run.period_s or 0.0) * 1e9
    if len(rx):
        plant_end_ns = max(plant_end_ns, rx["t_rx_ns"].max(), rx["t_applied_ns"].max())
    not_received = sent[~sent["cmd_seq"].isin(received)]
    late = not_received["t_cmd_sent_ns"] > plant_end_ns
    return LostMessages(
        states_sent=len(plant),
        states_processed=len(ctrl),
        states_skipped=skipped,
        states_lost=max(0, missing - skipped),
        states_unanswered_at_end=int((~in_life).sum()),
        commands_sent=len(sent),
        commands_received=int(len(received)),
        commands_lost=int((~late).sum()),
        commands_after_plant_end=int(late.sum()),
        lost_command_seqs=tuple(int(s) for s in not_received.loc[~late, "cmd_seq"]),
    )


def message_accounting(run: Run) -> dict:
    """Every message of the run, per direction: sent, delivered, lost, refused (by reason).

    ``state`` is plant -> controller, ``command`` controller -> plant. Per direction:

    sent:        messages the sender's link accepted, less the start-up re-sends of state 0
                 (``handshake_resends``: how many depends on when the controller came up; the
                 receiver drops those it gets as ``duplicates``).
    delivered:   messages the receiver's link passed on (after its checks, duplicates dropped).
    rejected:    by reason, what the receiver refused: the link's checks (``truncated``,
                 ``bad_crc``, ``foreign`` (not signed / sealed with this run's key),
                 ``unknown_id``, ``wrong_direction``, ``bad_counter``, ``incomplete``...) and,
                 for commands, the plant's own (``answers_unsent_state``, ``bad_length``,
                 ``answers_undelivered_state``) plus, in lockstep, the simulated corruptions.
    rejected_total, duplicates (dropped by the receiver), faults (what the channel injected),
    and ``lost``: from :func:`lost_messages`.
    """
    ph = run.meta.get("plant_header") or {}
    ch = run.meta.get("controller_header") or {}
    p_link, c_link = ph.get("link_stats") or {}, ch.get("link_stats") or {}
    summary = ph.get("summary") or {}
    channel = summary.get("channel") or {}
    lost = lost_messages(run)

    def direction(tx: dict, rx: dict, extra_rejected: dict, injected: dict, lost_n: int) -> dict:
        rejected: dict[str, int] = {}
        for src in (rx.get("rejected") or {}, extra_rejected):
            for reason, n in src.items():
                if n:
                    rejected[reason] = rejected.get(reason, 0) + int(n)
        faults = {k: int(v) for k, v in {**{k: v for k, v in tx.items() if k.startswith("fault_")}, **injected}.items() if v}
        # what the channel model dropped is injected; anything else lost, the network (or the transport) did
        lost_by_network = max(0, lost_n - faults.get("fault_dropped", 0))
        return {"sent": int(tx.get("sent", 0)), "delivered": int(rx.get("received", 0)), "lost": lost_n,
                "lost_by_network": lost_by_network, "rejected": dict(sorted(rejected.items())),
                "rejected_total": sum(rejected.values()), "duplicates": int(rx.get("duplicates", 0)), "faults": faults}

    kept = summary.get("kept_from_input") or {}
    cmd_extra = dict(summary.get("refused") or {})
    if kept.get("corrupted"):  # lockstep: the channel stands in for the plant's CRC check
        cmd_extra["bad_crc"] = cmd_extra.get("bad_crc", 0) + int(kept["corrupted"])
    state = direction(p_link, c_link, {}, channel.get("state") or {}, lost.states_lost)
    resends = int(summary.get("handshake_resends", 0))
    state["sent"] = max(0, state["sent"] - resends)
    state["handshake_resends"] = resends
    return {
        "state": state,
        "command": direction(c_link, p_link, cmd_extra, channel.get("command") or {}, lost.commands_lost),
    }



def _controller_died(run: Run) -> bool:
    info = run.meta.get("run") or {}
    code = (info.get("exit") or {}).get("controller") if isinstance(info.get("exit"), dict) else None
    return bool(info.get("controller_died")) or (code not in (None, 0))
