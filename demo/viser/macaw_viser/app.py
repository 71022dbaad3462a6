"""The viser application: the scene of the chosen task's rollouts side by side, and the
GUI (task choice, timeline, play/pause, speed, loop, camera follow, reward plot)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import mujoco
import numpy as np
import viser
import viser.uplot

from .rollout import RolloutError, check_model, task_text
from .scene import ACCENT, RolloutView, lane_spacing, load_model
from .sources import Pair

SPEEDS = (0.1, 4.0)


class Viewer:
    """Serves `pairs` on a viser server at `host:port` (port 0: any free port)."""

    def __init__(
        self,
        pairs: list[Pair],
        models_dir: Path,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        speed: float = 1.0,
        play: bool = True,
        follow: bool = True,
        verbose: bool = True,
    ) -> None:
        if not pairs:
            raise RolloutError("nothing to show: no rollouts")
        self.pairs = {p.key: p for p in pairs}
        self.models_dir = Path(models_dir)
        # Check every pair against its model before the server starts, so bad input
        # fails with its message and nothing half-started.
        self._models: dict[str, tuple[mujoco.MjModel, Path]] = {}
        for pair in pairs:
            for r in pair.rollouts():
                model, path = self._model(r.model_file)
                check_model(r, model, path)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.views: list[RolloutView] = []
        self.frame = 0

        self.server = viser.ViserServer(host=host, port=port, label="macaw rollouts", verbose=verbose)
        self.server.scene.set_up_direction("+z")
        # Everything shown hangs below /world; "camera follows" shifts /world so that the
        # bodies stay in view while the camera is the user's alone.
        self.world = self.server.scene.add_frame("/world", show_axes=False)
        self.server.scene.add_grid(
            "/world/ground",
            width=80.0,
            height=80.0,
            plane="xy",
            cell_size=0.5,
            section_size=2.0,
            plane_color=(236, 240, 236),
            plane_opacity=1.0,
            shadow_opacity=0.3,
        )
        speed = min(max(float(speed), SPEEDS[0]), SPEEDS[1])
        self._build_gui(pairs, speed, play, follow)
        self.load(pairs[0].key)

    # -- models and rollouts -------------------------------------------------------------
    def _model(self, model_file: str) -> tuple[mujoco.MjModel, Path]:
        if model_file not in self._models:
            self._models[model_file] = load_model(self.models_dir, model_file)
        return self._models[model_file]

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def frames(self) -> int:
        return max(v.frames for v in self.views)

    def load(self, key: str) -> None:
        """Shows the pair `key` ("<env> task <k>") from its first state."""
        with self._lock:
            pair = self.pairs[key]
            for v in self.views:
                v.remove()
            rollouts = pair.rollouts()
            model, path = self._model(rollouts[0].model_file)
            spacing = lane_spacing(model, rollouts)
            views = []
            for i, r in enumerate(rollouts):
                lateral = (i - (len(rollouts) - 1) / 2) * spacing
                views.append(
                    RolloutView(
                        self.server.scene, model, path, r, f"world/{r.role}", np.array([0.0, -lateral, 0.0])
                    )
                )
            self.views = views
            self.pair = pair
            if self.choice.value != key:
                self.choice.value = key  # its callback sees the pair loaded
            self.frame = 0
            self._update_info()
            self._update_plot()
            self.slider.max = self.frames - 1
            self.slider.value = 0
            self.set_frame(0)
            center = np.mean([v.world_position(0) for v in self.views], axis=0)
            # Position first, then the target (the order viser's own example uses).
            self.server.initial_camera.position = tuple(
                center + (-1.5, -2.0 - 1.2 * spacing, 1.0 + 1.2 * spacing)
            )
            self.server.initial_camera.look_at = tuple(center)
            # Clients already connected get the new task's view too.
            for client in self.server.get_clients().values():
                try:
                    client.camera.position = self.server.initial_camera.position
                    client.camera.look_at = self.server.initial_camera.look_at
                except AssertionError:
                    pass  # camera not reported yet: the initial camera applies

    def set_frame(self, t: int) -> None:
        """Shows state `t` of every rollout (shorter ones stay on their last state)."""
        with self._lock:
            t = int(min(max(t, 0), self.frames - 1))
            self.frame = t
            if int(self.slider.value) != t:
                self.slider.value = t  # keeps the timeline in step (its callback sees t)
            with self.server.atomic():
                for v in self.views:
                    v.show(t)
                self._follow()
            self._update_readout()

    # -- GUI -----------------------------------------------------------------------------
    def _build_gui(self, pairs: list[Pair], speed: float, play: bool, follow: bool) -> None:
        gui = self.server.gui
        with gui.add_folder("Rollouts"):
            self.choice = gui.add_dropdown(
                "task", [p.key for p in pairs], initial_value=pairs[0].key
            )
            self.info = gui.add_markdown("")
        with gui.add_folder("Playback"):
            self.slider = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)
            self.play_button = gui.add_button("Pause" if play else "Play")
            self.steps = gui.add_button_group("frame", ("|<", "-1", "+1", ">|"))
            self.speed = gui.add_slider("speed", min=SPEEDS[0], max=SPEEDS[1], step=0.1, initial_value=speed)
            self.loop = gui.add_checkbox("loop", True)
            self.follow = gui.add_checkbox("camera follows", follow)
        self.reward_folder = gui.add_folder("Reward")
        with self.reward_folder:
            self.readout = gui.add_markdown("")
        self.plot: viser.GuiUplotHandle | None = None
        self.playing = play

        @self.choice.on_update
        def _(_: viser.GuiEvent) -> None:
            if self.choice.value != self.pair.key:
                self.load(self.choice.value)

        @self.slider.on_update
        def _(_: viser.GuiEvent) -> None:
            if int(self.slider.value) != self.frame:
                self.set_frame(int(self.slider.value))

        @self.follow.on_update
        def _(_: viser.GuiEvent) -> None:
            with self._lock:
                self._follow()

        @self.play_button.on_click
        def _(_: viser.GuiEvent) -> None:
            self.set_playing(not self.playing)

        @self.steps.on_click
        def _(_: viser.GuiEvent) -> None:
            step = {"|<": -10**9, "-1": -1, "+1": 1, ">|": 10**9}[self.steps.value]
            self.set_playing(False)
            self.slider.value = int(min(max(self.frame + step, 0), self.frames - 1))

    def set_playing(self, playing: bool) -> None:
        self.playing = playing
        self.play_button.label = "Pause" if playing else "Play"

    def _update_info(self) -> None:
        r0 = self.pair.rollouts()[0]
        lines = [
            f"**{r0.env}**, task {r0.task}: {task_text(r0.task_params)}",
            "",
            f"{r0.model_file}, dt {r0.dt:g} s, MuJoCo {r0.mujoco_version}",
            "",
        ]
        for v in self.views:
            r = v.rollout
            end = " (terminated)" if r.terminated.any() else ""
            lane = f"lane y = {v.offset[1]:+.2f} m"
            lines.append(
                f"- **{r.role}** ({lane}): {r.steps} steps{end}, return "
                f"{r.total_reward:.2f}, policy `{r.policy}`, seed {r.seed}, `{r.path.name}`"
            )
        self.info.content = "\n".join(lines)

    def _update_plot(self) -> None:
        steps = max(v.rollout.steps for v in self.views)
        x = np.arange(1, steps + 1, dtype=np.float64)
        data = [x]
        series = [viser.uplot.Series(label="step")]
        for v in self.views:
            y = np.full(steps, np.nan)
            y[: v.rollout.steps] = v.rollout.rewards
            data.append(y)
            rgb = ACCENT.get(v.rollout.role, ACCENT["rollout"])
            series.append(
                viser.uplot.Series(label=v.rollout.role, stroke=f"rgb{rgb}", width=2)
            )
        if self.plot is not None:
            self.plot.remove()
        with self.reward_folder:
            self.plot = self.server.gui.add_uplot(
                data=tuple(data),
                series=tuple(series),
                title="reward per step",
                scales={"x": viser.uplot.Scale(time=False, auto=True)},
                legend=viser.uplot.Legend(show=True),
                aspect=1.6,
            )

    def _update_readout(self) -> None:
        t = self.frame
        parts = [f"step **{t}** / {self.frames - 1}, t = {t * self.views[0].rollout.dt:.2f} s", ""]
        for v in self.views:
            r = v.rollout
            k = min(t, r.steps)
            now = f"{r.rewards[k - 1]:+.3f}" if k > 0 else "-"
            vx = 0.0
            if k > 0:
                vx = (v.xpos[k, v.torso, 0] - v.xpos[k - 1, v.torso, 0]) / r.dt
            parts.append(
                f"- {r.role}: reward {now}, return so far {r.rewards[:k].sum():+.2f}, "
                f"torso v_x {vx:+.2f} m/s"
            )
        self.readout.content = "\n".join(parts)

    def _follow(self) -> None:
        """With "camera follows": shifts the world so that the rollouts' mean torso stays
        where it was at the first state (horizontally)."""
        shift = np.zeros(3)
        if self.follow.value:
            start = np.mean([v.world_position(0) for v in self.views], axis=0)
            now = np.mean([v.world_position(self.frame) for v in self.views], axis=0)
            shift[:2] = (start - now)[:2]
        self.world.position = shift

    # -- playback ------------------------------------------------------------------------
    def tick(self) -> None:
        """Advances one frame (wrapping around when looping, else stopping at the end)."""
        with self._lock:
            nxt = self.frame + 1
            if nxt >= self.frames:
                if not self.loop.value:
                    self.set_playing(False)
                    return
                nxt = 0
            self.slider.value = nxt

    def _run(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                dt = self.views[0].rollout.dt / max(float(self.speed.value), 1e-3)
                if self.playing:
                    self.tick()
            next_at = max(next_at + dt, time.monotonic())
            self._stop.wait(max(0.0, next_at - time.monotonic()))

    def start(self) -> None:
        """Starts the playback thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="macaw-viser-playback", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stops playback and the server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.server.stop()

    def serve_forever(self) -> None:
        self.start()
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()
