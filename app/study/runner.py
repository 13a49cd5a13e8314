"""Running a study: the journal of finished steps, :class:`StudyRunner` (acquire → process →
evaluate → render per point, with caching and resume) and :func:`run_study`."""
from __future__ import annotations

import dataclasses
import json
import math
import statistics
import time
import uuid
from pathlib import Path
from typing import Callable

import numpy as np

from nearfield import io, srgbe
from nearfield.acquire import simulate as sim
from nearfield.cluster import worker_setup
from nearfield.errors import BackendError, ConfigError, NearfieldError
from nearfield.journal import Journal
from nearfield.modelfile import load_model, save_model
from nearfield.process import pipeline
from nearfield.process.evaluate import evaluate_like, relative_l2
from nearfield.render.backends import create_backend, cpu_seconds
from nearfield.render.mitsuba_render import compare
from nearfield.render.scene import load_scene

from ..truth_render import render_truth
from .analyses import (image_noise_summary, least_noisy, model_distances, noise_sweep, plane_evaluations,
                       recorded_analysis)
from .config import JOURNAL, JOURNAL_VERSION, RESULTS, RenderChoice, StudyConfig, load_study
from .points import (Point, acquisition_key, content_hash, expand, named_files, pinned_evaluation,
                     resolve_acquisition, scene_identity)
from .report import write_report


class _Journal(Journal):
    """``DIR/journal.json``: finished acquisitions, models, truth renders, GL timings and
    points, each keyed by a content hash; rewritten atomically after every step."""

    SECTIONS = ("acquisitions", "models", "truths", "gl", "points", "analyses")

    def __init__(self, path: Path):
        super().__init__(path, {"version": JOURNAL_VERSION, **{k: {} for k in self.SECTIONS}})
        if self.exists():
            d = self.load()
            if d.get("version") != JOURNAL_VERSION:
                raise ConfigError(f"{path}: journal version {d.get('version')!r}, this nearfield "
                                  f"writes {JOURNAL_VERSION}; use another output folder")
            for k in self.SECTIONS:
                self.data[k] = d.get(k, {})

    def get(self, section: str, key: str):
        return self.data[section].get(key)

    def put(self, section: str, key: str, rec: dict) -> None:
        self.data[section][key] = rec
        self.save()


def images_done_time(marks, n_images, cpu: bool = False):
    """Seconds from start to the last acquisition image (before the truth planes): wall
    clock, or CPU (``cpu``) — marks are (done, total, wall s, CPU s)."""
    k = 3 if cpu else 2
    for m in marks:
        if m[0] >= n_images:
            return m[k]
    return marks[-1][k] if marks else 0.0


class StudyRunner:
    """Runs the points of a study into ``out``. ``backends``: {name: RenderBackend}
    (default Mitsuba and GL); ``work``: cache folder for datasets, models and truth
    renders (default ``out/work``); ``progress(message)`` is called before each step.
    ``client``: a ``distributed.Client``: the points run in parallel on its workers
    (:meth:`run`)."""

    def __init__(self, study: StudyConfig, out, *, work=None, backends=None,
                 progress: Callable[[str], None] | None = None, strict: bool = False, client=None):
        self.study = study
        self.client = client
        self.strict = strict
        self.out = Path(out)
        self.work = Path(work) if work else self.out / "work"
        self.backends = backends if backends is not None else {
            "mitsuba": create_backend("mitsuba"),
            "gl": create_backend("gl", frames=study.gl.frames, warmup=study.gl.warmup)}
        self.progress = progress or (lambda msg: None)
        self.points = expand(study)
        self.journal = _Journal(self.out / JOURNAL)
        self._pinned: dict[str, list[str]] = {}
        self._configs: dict[str, tuple] = {}
        self._scenes: dict[tuple, object] = {}
        self._scene_ids: dict[str, str] = {}
        self.calls = {"simulate": 0, "process": 0, "render": 0, "truth": 0}
        self._resolve_all()
        self._take_over()

    # -- configs --------------------------------------------------------------------
    def _resolve_all(self):
        """Resolve (and so validate) every point's acquisition config before running
        anything: a bad axis value fails the study at once, naming the point."""
        for p in self.points:
            if p.source.name not in self._pinned:
                base = Point(p.source, self.study.base, [("base", "base")])
                cfg, _ = resolve_acquisition(base)
                self._pinned[p.source.name] = pinned_evaluation(cfg)
            try:
                cfg, over = resolve_acquisition(p, self._pinned[p.source.name])
            except ConfigError as e:
                where = ", ".join(f"{a}={v}" for a, v in p.memberships)
                raise ConfigError(f"{self.study.path}: source {p.source.name!r}, point {where}: {e}") from None
            self._configs[p.id] = (cfg, over)
        # points whose resolved acquisition, model and rendering agree are one point
        merged: dict[str, Point] = {}
        configs = {}
        for p in self.points:
            cfg, over = self._configs[p.id]
            key = content_hash([p.source.name, acquisition_key(cfg), p.choice.model, p.choice.storage,
                         p.choice.render.to_dict()])
            if key in merged:
                merged[key].memberships += [m for m in p.memberships if m not in merged[key].memberships]
            else:
                merged[key] = Point(p.source, p.choice, list(p.memberships), key)
                configs[key] = (cfg, over)
        self.points, self._configs = list(merged.values()), configs

    #: the journal sections a report's results.json carries (besides the point records)
    PORTABLE = ("analyses", "truths", "gl")

    def _take_over(self) -> None:
        """Seed the journal with what ``out/results.json`` holds and the journal lacks: the
        finished records of this study's points (matched by their content keys, which do not
        depend on where the checkout lies) and the analyses, truth renders and GL timings it
        carries. So a report kept without its journal and work folder (committed, copied to
        another machine) can be rewritten with ``--report-only`` or extended: a rerun makes only
        the points it lacks."""
        path = self.out / RESULTS
        if not path.is_file():
            return
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise ConfigError(f"{path}: cannot read the study's results: {e}") from None
        if not isinstance(d, dict) or not isinstance(d.get("points", []), list) \
                or not isinstance(d.get("journal", {}), dict):
            raise ConfigError(f"{path}: not a study's results (expected a table with a list 'points')")
        ids = {p.id for p in self.points}
        # in memory only (listing the points writes nothing): the next journaled step saves them
        for r in d.get("points", []):
            if isinstance(r, dict) and r.get("final") and r.get("id") in ids \
                    and self.journal.get("points", r["id"]) is None:
                self.journal.data["points"][r["id"]] = r
        for section in self.PORTABLE:
            entries = d.get("journal", {}).get(section, {})
            for k, v in (entries.items() if isinstance(entries, dict) else ()):
                if isinstance(v, dict) and self.journal.get(section, k) is None:
                    self.journal.data[section][k] = v

    def portable_journal(self) -> dict:
        """{section: {key: record}}: the analyses, truth renders and GL timings of this study's
        current points, as results.json carries them (:meth:`_take_over` reads them back)."""
        truths, gl = {}, {}
        for p in self.points:
            k = self.truth_key(p, p.choice.render)
            if self.journal.get("truths", k) is not None:
                truths[k] = self.journal.get("truths", k)
            rec = self.journal.get("points", p.id) or {}
            for s in self.study.gl.scenes if rec.get("model_key") else ():
                g = self.journal.get("gl", self.gl_key(rec["model_key"], s))
                if g is not None:
                    gl[self.gl_key(rec["model_key"], s)] = g
        names = {s.name for s in self.study.sources}
        analyses = {k: r for k, r in self.journal.data["analyses"].items() if r.get("source") in names}
        return {"analyses": analyses, "truths": truths, "gl": gl}

    def config(self, point: Point):
        return self._configs[point.id][0]

    # -- steps ----------------------------------------------------------------------
    def acquire(self, point: Point) -> tuple[str, dict]:
        cfg, over = self._configs[point.id]
        key = acquisition_key(cfg)
        folder = self.work / "datasets" / key
        rec = self.journal.get("acquisitions", key)
        if rec is not None and (folder / "dataset.json").is_file():
            return key, {**rec, "reused": True}
        self.progress(f"{point.source.name}: simulate-acquire {key}")
        rec = acquire_step(cfg, folder, over)
        self.calls["simulate"] += 1
        self.journal.put("acquisitions", key, rec)
        return key, {**rec, "reused": False}

    def make_model(self, akey: str, point: Point) -> tuple[str, dict]:
        c = point.choice
        mkey = content_hash([akey, c.model, c.storage])
        path = self.work / "models" / f"{mkey}.exr"
        rec = self.journal.get("models", mkey)
        if rec is not None and path.is_file():
            return mkey, {**rec, "reused": True}
        self.progress(f"{point.source.name}: process {c.model}/{c.storage}")
        rec = model_step(self.work / "datasets" / akey, path, c.model, c.storage)
        self.calls["process"] += 1
        self.journal.put("models", mkey, rec)
        return mkey, {**rec, "reused": False}

    def scene(self, path: str, width: int, height: int):
        key = (path, width, height)
        if key not in self._scenes:
            self._scenes[key] = load_scene(path).with_camera(width=width, height=height)
        return self._scenes[key]

    def truth_key(self, point: Point, choice: RenderChoice) -> str:
        """Key of the truth render a point's room render is compared with: one per (source,
        scene, size, reference integrator and depth, spp, seed)."""
        room = self.study.room
        integrator, depth = choice.reference()
        cfg = self.config(point)
        src = cfg.source.to_dict()
        return content_hash([src, named_files(src, cfg.base_dir), self._scene_id(room.scene), room.width,
                             room.height, integrator, depth, room.truth_spp, room.seed])

    def truth_render(self, akey: str, point: Point, choice: RenderChoice) -> tuple[dict, np.ndarray | None]:
        """The room lit by the true source, once per (source, scene, reference setting)."""
        room = self.study.room
        integrator, depth = choice.reference()
        key = self.truth_key(point, choice)
        path = self.work / "truth" / f"{key}.exr"
        rec = self.journal.get("truths", key)
        if rec is not None and (rec.get("error") or path.is_file()):
            return rec, (io.read_image(path).astype(np.float64)[..., :3] if path.is_file() else None)
        self.progress(f"{point.source.name}: truth render ({integrator}, depth {depth})")
        rec, mean = truth_step(self.work / "datasets" / akey, self.scene(room.scene, room.width, room.height),
                               path, integrator, depth, room.truth_spp, room.seed)
        if mean is not None:
            self.calls["truth"] += 1
        self.journal.put("truths", key, rec)
        return rec, mean

    def render_point(self, akey: str, mkey: str, point: Point) -> dict:
        """Room render of the point's model and its error against the truth render."""
        room = self.study.room
        ch = point.choice.render
        if not room.enabled:
            return {"render_note": "room renders disabled (room.enabled = false)", "final": True}
        be = self.backends.get(ch.backend)
        reason = "no such back end" if be is None else be.available()
        if reason:
            return {"render_note": f"{ch.backend}: {reason}", "final": False}
        trec, truth = self.truth_render(akey, point, ch)
        self.progress(f"{point.source.name}: render {ch.backend} {ch.integrator if ch.backend == 'mitsuba' else ''}")
        out = render_step(be, self.journal.get("models", mkey)["file"], self.scene(room.scene, room.width, room.height),
                          ch, room.seed, trec, truth)
        self.calls["render"] += 1
        return out

    def _scene_id(self, path: str) -> str:
        """:func:`scene_identity`, read once per scene file for this runner (the keys of every
        point and GL timing use it)."""
        if path not in self._scene_ids:
            self._scene_ids[path] = scene_identity(path)
        return self._scene_ids[path]

    def gl_key(self, mkey: str, scene: str) -> str:
        """Key of the GL timing of model ``mkey`` in ``scene`` at this study's GL settings."""
        gl = self.study.gl
        return content_hash([mkey, self._scene_id(scene), gl.width, gl.height, gl.frames, gl.warmup])

    def gl_timings(self, point: Point, mkey: str) -> dict:
        """GL ms/frame of the point's model in the first GL scene (and, for the base
        point, every GL scene) with default options; {} when GL is unavailable."""
        gl = self.study.gl
        be = self.backends.get("gl")
        if not gl.timing or be is None or be.available():
            return {}
        is_base = ("base", "base") in point.memberships
        if not is_base and not any(a in gl.axes for a, _ in point.memberships):
            return {}
        if point.choice.render.backend == "gl":
            return {}                 # a GL point is timed by its own render
        scenes = gl.scenes if is_base else gl.scenes[:1]
        out = {}
        for s in scenes:
            key = self.gl_key(mkey, s)
            rec = self.journal.get("gl", key)
            if rec is None:
                self.progress(f"{point.source.name}: GL timing {Path(s).name}")
                scene = self.scene(s, gl.width, gl.height)
                try:
                    model = self._cached(point.source.name, "models", mkey, "file", why="a GL timing")
                    _, ms, mv = be.frame_times(load_model(model), scene, {}, moving=True)
                except BackendError:
                    return {}         # not recorded: a rerun tries again (the point still counts)
                rec = {"scene": s, "triangles": scene.triangle_count(), "ms": ms, "moving_ms": mv,
                       "median_ms": statistics.median(ms), "moving_median_ms": statistics.median(mv),
                       "size": [gl.width, gl.height]}
                self.journal.put("gl", key, rec)
            out[Path(s).stem] = rec
        return out

    def run_point(self, point: Point) -> dict:
        done = self.journal.get("points", point.id)
        if done is not None and done.get("final"):
            return self.current(point, done)
        cfg = self.config(point)
        try:
            akey, arec = self.acquire(point)
            mkey, mrec = self.make_model(akey, point)
            rrec = self.render_point(akey, mkey, point)
            glrec = self.gl_timings(point, mkey)
        except NearfieldError as e:
            if self.strict:
                raise
            # one failing point does not stop the study: it is reported (and retried on rerun)
            rec = _failed_record(point, e)
            self.journal.put("points", point.id, rec)
            return rec
        rec = _point_record(point, cfg, akey, arec, mkey, mrec, rrec, glrec)
        # GL timings missing because GL is absent do not keep a point open: a rerun after
        # the renderer lands adds them (see run); a GL *render* choice does (final False)
        rec["final"] = bool(rrec.get("final"))
        self.journal.put("points", point.id, rec)
        return rec

    def run(self) -> list[dict]:
        """Run every point, then the analyses across them (:meth:`analyse`); ``progress``
        gets one ``[n/N] …`` line per point with the points done / total, the elapsed time and
        the ETA (:func:`eta_text`). With a client, the points run on its workers at once
        (:meth:`_run_on_cluster`)."""
        records = self._run_on_cluster() if self.client is not None else self._run_serial()
        self.analyse(records)
        return records

    # -- analyses across points -------------------------------------------------------
    def analyse(self, records: list[dict]) -> None:
        """Per source, from its finished points: where its rig is blind (the base
        dataset's recorded light, for each model kind made from it), the distance of the
        base model from the least noisy one of its noise sweep (the projection limit), and
        the plane pictures of its point-sampled acquisitions beside the base. Each is
        journaled under "analyses" by the content of its inputs, so a rerun redoes none."""
        by_src: dict[str, list[dict]] = {}
        for r in records:
            if r is not None and r.get("final"):
                by_src.setdefault(r["source"], []).append(r)
        spec = {s.name: s for s in self.study.sources}
        for src, recs in by_src.items():
            base = next((r for r in recs if ["base", "base"] in r["memberships"]), None)
            if base is None or src not in spec:
                continue
            akey = base["dataset_key"]
            kinds = {r["model"]: r["model_key"] for r in recs
                     if r["dataset_key"] == akey and r["storage"] == "float32"}
            if spec[src].recorded:
                self._analysis(src, "recorded", [akey, sorted(kinds.items())],
                               lambda: recorded_analysis(self._cached(src, "acquisitions", akey, "folder"),
                                                         {k: self._cached(src, "models", m, "file")
                                                          for k, m in kinds.items()}))
            best = least_noisy(noise_sweep(self.study, recs, base))
            if best is not None and best["id"] != base["id"]:
                self._analysis(src, "limit", [base["model_key"], best["model_key"]],
                               lambda: {"best": best["id"], "planes": model_distances(
                                   self._cached(src, "models", base["model_key"], "file"),
                                   self._cached(src, "models", best["model_key"], "file"),
                                   self._cached(src, "acquisitions", akey, "folder"))})
            holes = [r for r in recs if r.get("filter_kind") == "pinhole"]
            if holes:
                cols = [base] + sorted(holes, key=lambda r: r.get("images") or 0)
                png = self.out / f"planes_{''.join(c if c.isalnum() else '_' for c in src)}.png"
                self._analysis(src, "pictures", [[(r["id"], r["model_key"]) for r in cols], png.name],
                               lambda: _plane_pictures(src, cols, [self._cached(src, "models", r["model_key"], "file")
                                                                   for r in cols],
                                                       self._cached(src, "acquisitions", akey, "folder"), png),
                               need=png)

    def _cached(self, src: str, section: str, key: str, field: str, why: str = "an analysis") -> str:
        """The file or folder of a cached dataset or model that ``why`` reads for a finished
        point; a clear error when the cache lacks it (points taken over from a report's
        results.json, whose work folder is not this one)."""
        rec = self.journal.get(section, key)
        path = rec.get(field) if rec else None
        if not path or not Path(path).exists():
            kind = "dataset" if section == "acquisitions" else "model"
            raise NearfieldError(f"{src}: {why} reads the {kind} {key}, which the work folder "
                                 f"{self.work} does not hold (its points were taken over from "
                                 f"{self.out / RESULTS}): run the study with the work folder that made them")
        return path

    def _analysis(self, src: str, what: str, inputs, compute, need: Path | None = None) -> dict:
        """The journaled analysis ``what`` of ``src`` for ``inputs``, computed if missing; with
        ``need`` (a file it writes), also when that file is missing or is not the one it
        wrote (its SHA-256 is journaled): a file left by other inputs is made again."""
        key = content_hash([what, src, inputs])
        rec = self.journal.get("analyses", key)
        stale = need is not None and (not need.is_file() or rec is None
                                      or rec.get("file_sha256") != io.sha256_file(need))
        if rec is None or stale:
            self.progress(f"{src}: {what}")
            rec = {"source": src, "analysis": what, **compute()}
            if need is not None:
                rec["file_sha256"] = io.sha256_file(need)
            self.journal.put("analyses", key, rec)
        return rec

    def analyses(self, what: str) -> dict[str, dict]:
        """{source: record} of the journaled analyses of kind ``what`` for this study's
        current inputs (those of sources no longer in the study are left out)."""
        names = {s.name for s in self.study.sources}
        return {r["source"]: r for r in self.journal.data["analyses"].values()
                if r.get("analysis") == what and r.get("source") in names}

    def _run_serial(self) -> list[dict]:
        records = []
        gl = self.backends.get("gl")
        gl_ok = gl is not None and not gl.available()
        t0 = time.perf_counter()
        ran: list[float] = []        # seconds of the points computed in this run (not journaled ones)
        todo = sum(1 for p in self.points if not (self.journal.get("points", p.id) or {}).get("final"))
        for n, p in enumerate(self.points):
            rec = self.journal.get("points", p.id)
            self.progress(f"[{n + 1}/{len(self.points)}] {p.source.name}: "
                          + ", ".join(f"{a}={v}" for a, v in p.memberships)
                          + f"  ({n} done, {eta_text(time.perf_counter() - t0, ran, todo - len(ran))})")
            t1 = time.perf_counter()
            was_final = bool(rec and rec.get("final"))
            if rec is not None and rec.get("final") and gl_ok and self.study.gl.timing:
                # finished before the GPU renderer was there, or with other GL settings: the
                # timings of the current settings (journaled, so cheap when already done)
                g = self.gl_timings(p, rec["model_key"])
                if g != (rec.get("gl") or {}):
                    rec = {**rec, "gl": g}
                    self.journal.put("points", p.id, rec)
            records.append(self.run_point(p))
            if not was_final:
                ran.append(time.perf_counter() - t1)
        return records


    def _refresh_gl(self) -> None:
        """GL timings of the finished points at the current GL settings (journaled, so
        cheap when already done), as :meth:`run` does point by point."""
        gl = self.backends.get("gl")
        if gl is None or gl.available() or not self.study.gl.timing:
            return
        for p in self.points:
            rec = self.journal.get("points", p.id)
            if rec is not None and rec.get("final"):
                g = self.gl_timings(p, rec["model_key"])
                if g != (rec.get("gl") or {}):
                    self.journal.put("points", p.id, {**rec, "gl": g})

    def _run_on_cluster(self) -> list[dict]:
        """:meth:`run` on ``self.client``: every acquisition, model, truth render and Mitsuba
        room render still to make is one task on the cluster, each once however many points
        share it (the same keys as the serial run), a task starting when the steps it reads
        are done; so points run side by side. The steps are the serial run's functions
        (:func:`acquire_step`, :func:`model_step`, :func:`truth_step`, :func:`render_step`,
        each timed in its worker process), writing into the work folder (shared by the
        workers); this process alone writes the journal, as each step arrives, and the GL
        timings and GL renders (the GPU of this machine). Same points, same records."""
        from distributed import as_completed       # only here: the serial path imports no dask
        client, room, run_id = self.client, self.study.room, uuid.uuid4().hex[:8]
        self._refresh_gl()
        t0 = time.perf_counter()
        todo = [p for p in self.points if not (self.journal.get("points", p.id) or {}).get("final")]
        futures: dict[tuple, object] = {}
        owner: dict[tuple, str] = {}
        needs: dict[str, list[tuple]] = {}
        plan: dict[str, dict] = {}

        def submit(step, key, pid, fn, *args):
            k = (step, key)
            if k not in futures:
                futures[k] = client.submit(_remote, fn, *args, key=f"nearfield-study-{run_id}-{step}-{key}",
                                           pure=False, retries=0)
                owner[k] = pid
            needs[pid].append(k)
            return futures[k]

        for p in todo:
            needs[p.id] = []
            cfg, over = self._configs[p.id]
            akey = acquisition_key(cfg)
            folder = self.work / "datasets" / akey
            rec = self.journal.get("acquisitions", akey)
            a = None if rec is not None and (folder / "dataset.json").is_file() else \
                submit("acquisitions", akey, p.id, acquire_step, cfg, folder, over)
            c = p.choice
            mkey = content_hash([akey, c.model, c.storage])
            mpath = self.work / "models" / f"{mkey}.exr"
            rec = self.journal.get("models", mkey)
            m = None if rec is not None and mpath.is_file() else \
                submit("models", mkey, p.id, _after, [a], model_step, folder, mpath, c.model, c.storage)
            plan[p.id] = {"akey": akey, "mkey": mkey}
            ch = c.render
            be = self.backends.get(ch.backend)
            if not room.enabled or be is None or be.available():
                continue                       # render_point says why, on this side
            integrator, depth = ch.reference()
            tkey = self.truth_key(p, ch)
            tpath = self.work / "truth" / f"{tkey}.exr"
            trec = self.journal.get("truths", tkey)
            scene = self.scene(room.scene, room.width, room.height)
            if trec is not None and (trec.get("error") or tpath.is_file()):
                truth = (trec, io.read_image(tpath).astype(np.float64)[..., :3] if tpath.is_file() else None)
                first = False
            else:
                truth = submit("truths", tkey, p.id, _after, [a], truth_step, folder, scene, tpath,
                               integrator, depth, room.truth_spp, room.seed)
                first = owner[("truths", tkey)] == p.id
            if ch.backend == "mitsuba":
                # the serial run compares its first point with the float64 mean it has just
                # computed and the later ones with the float32 file: so here too
                submit("renders", p.id, p.id, _remote_render, be, mpath, scene, ch, room.seed, truth,
                       first, [m])

        results: dict[tuple, object] = {}
        errors: dict[tuple, BaseException] = {}
        finished: set[str] = set()
        index = {f.key: k for k, f in futures.items()}

        def finish(p: Point) -> None:
            cfg = self.config(p)
            pl = plan[p.id]
            try:
                for k in needs[p.id]:
                    if k in errors:
                        raise errors[k]
                arec = {**self.journal.get("acquisitions", pl["akey"]),
                        "reused": owner.get(("acquisitions", pl["akey"])) != p.id}
                mrec = {**self.journal.get("models", pl["mkey"]), "reused": owner.get(("models", pl["mkey"])) != p.id}
                rrec = results.get(("renders", p.id))
                if rrec is None:
                    rrec = self.render_point(pl["akey"], pl["mkey"], p)
                glrec = self.gl_timings(p, pl["mkey"])
            except NearfieldError as e:
                if self.strict:
                    raise
                rec = _failed_record(p, e)
                self.journal.put("points", p.id, rec)
            else:
                rec = _point_record(p, cfg, pl["akey"], arec, pl["mkey"], mrec, rrec, glrec)
                rec["final"] = bool(rrec.get("final"))
                self.journal.put("points", p.id, rec)
            finished.add(p.id)
            n = len(self.points) - len(todo) + len(finished)
            elapsed = time.perf_counter() - t0
            self.progress(f"[{n}/{len(self.points)}] {p.source.name}: "
                          + ", ".join(f"{a}={v}" for a, v in p.memberships)
                          + f"  ({n} done, {eta_text(elapsed, [elapsed / len(finished)], len(todo) - len(finished))})")

        def ready():
            for p in todo:
                if p.id not in finished and all(k in results or k in errors for k in needs[p.id]):
                    finish(p)

        try:
            ready()
            for fut in as_completed(list(futures.values())):
                k = index[fut.key]
                try:
                    value = fut.result()
                except NearfieldError as e:
                    errors[k] = e
                else:
                    results[k] = value
                    step, key = k
                    if step == "truths":
                        self.journal.put("truths", key, value[0])
                        self.calls["truth"] += value[1] is not None
                    elif step != "renders":
                        self.journal.put(step, key, value)
                        self.calls["simulate" if step == "acquisitions" else "process"] += 1
                    else:
                        self.calls["render"] += 1
                fut.release()
                ready()
        except BaseException:
            client.cancel(list(futures.values()))
            raise
        return [self.current(p, self.journal.get("points", p.id)) for p in self.points]

    def current(self, point: Point, rec: dict | None) -> dict | None:
        """A journaled point record as this study names it (its memberships), with the
        figures a journal written before they were recorded lacks (the images' noise, the
        filter kind) read from its dataset."""
        if rec is None:
            return None
        # the preset as this checkout names it (a record taken over from another one names its own)
        rec = {**rec, "memberships": [list(m) for m in point.memberships],
               "config": str(point.choice.config or point.source.config)}
        if rec.get("final") and rec.get("inv_spp") is None:
            a = self.journal.get("acquisitions", rec["dataset_key"]) or {}
            rec["filter_kind"], rec["images"] = self.config(point).filter.kind, a.get("images")
            if a.get("folder") and (Path(a["folder"]) / "dataset.json").is_file():
                rec.update(image_noise_summary(a["folder"]))
        return rec


def finished_times(folder: Path) -> dict:
    """A finished dataset's image count (files under images/ and calibration/) and the wall
    clock its run took, from its files' modification times: the images from the config
    (written first; a resumed run rewrites it, so from the first image if that is older) to
    the last image, the truth planes from there to the last truth file."""
    folder = Path(folder)
    shots = [p.stat().st_mtime for d in ("images", "calibration") if (folder / d).is_dir()
             for p in (folder / d).rglob("*") if p.is_file()]
    start = min([(folder / sim.CONFIG_FILE).stat().st_mtime] + shots)
    truth = [p.stat().st_mtime for p in (folder / "truth").rglob("*") if p.is_file()] \
        if (folder / "truth").is_dir() else []
    last = max(shots, default=start)
    return {"images": len(shots), "acquisition_s": max(0.0, last - start),
            "truth_s": max(0.0, max(truth, default=last) - last)}


def acquire_step(cfg, folder: Path, overrides) -> dict:
    """Simulate the acquisition ``cfg`` into ``folder`` (resuming what is there); its
    journal record: the images' and truth planes' wall clock and process CPU seconds."""
    folder = Path(folder)
    marks = []
    t0, c0 = time.perf_counter(), cpu_seconds()

    def prog(done, total):
        marks.append((done, total, time.perf_counter() - t0, cpu_seconds() - c0))
    res = sim.simulate(cfg, folder, resume=folder.exists(), progress=prog)
    total_s, total_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    n_planes = len(cfg.evaluation.planes)
    if not marks:
        # finished before this study saw it (a --work folder shared with another study):
        # nothing ran, so its clocks come from its files
        return {"folder": str(folder), "overrides": overrides, **finished_times(folder),
                "acquisition_cpu_s": None, "truth_cpu_s": None, "samples": 0,
                "estimator": res.plan.estimator, "time_estimated": True, **image_noise_summary(folder)}
    n_img = marks[-1][1] - n_planes
    times = resumed_times(marks, n_img, res.skipped, total_s, total_cpu, lambda: finished_times(folder))
    return {"folder": str(folder), "overrides": overrides, **times, "images": n_img, "samples": res.samples,
            "estimator": res.plan.estimator, **image_noise_summary(folder)}


def resumed_times(marks, n_images: int, skipped: int, total_s: float, total_cpu: float, from_files) -> dict:
    """The images' and truth planes' wall clock and CPU seconds of a run whose progress
    ``marks`` (done, total, wall s, CPU s) this process saw, ``skipped`` tasks already done
    (a resume keeps finished images, which come before the truth planes). Fresh: the marks
    split the run at its last image. Resumed with images still to make: their time scaled
    to the whole set (``time_estimated``). Resumed with every image there (this run made
    truth planes only): the images' wall clock from the files (``from_files()`` →
    :func:`finished_times`), their CPU unknown, and the whole run is truth."""
    img_s = images_done_time(marks, n_images)
    img_cpu = images_done_time(marks, n_images, cpu=True)
    made = n_images - min(skipped, n_images)
    if skipped > 0 and made == 0:
        return {"acquisition_s": from_files()["acquisition_s"], "truth_s": total_s,
                "acquisition_cpu_s": None, "truth_cpu_s": total_cpu, "time_estimated": True}
    if skipped > 0:
        img_s *= n_images / made
        img_cpu *= n_images / made
    return {"acquisition_s": img_s, "truth_s": max(0.0, total_s - img_s), "acquisition_cpu_s": img_cpu,
            "truth_cpu_s": max(0.0, total_cpu - img_cpu), "time_estimated": skipped > 0}


def model_step(folder: Path, path: Path, model_kind: str, storage_kind: str) -> dict:
    """Process the dataset ``folder`` into the model file ``path`` (``model_kind`` of
    :data:`nearfield.model.MODEL_KINDS`, ``storage_kind`` float32 | float16 | srgbe) and
    evaluate it on the truth planes; its journal record."""
    folder, path = Path(folder), Path(path)
    t0, c0 = time.perf_counter(), cpu_seconds()
    storage = "float32" if storage_kind == "srgbe" else storage_kind    # sRGBE: coded below
    res = pipeline.process_dataset(folder, path, model_kind=model_kind, storage=storage)
    codec = {}
    if storage_kind == "srgbe":
        model, codec = _srgbe_roundtrip(load_model(path))
        save_model(model, path, storage="float32")
    proc_s, proc_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    model = load_model(path)              # what is stored is what is judged
    t1 = time.perf_counter()
    planes = _evaluate(model, path, folder)
    return {"file": str(path), "processing_s": proc_s, "processing_cpu_s": proc_cpu,
            "evaluation_s": time.perf_counter() - t1,
            "planes": planes, "kind": model.kind, "storage": storage_kind, "codec": codec,
            "flux_W": res.report.get("flux_W"), "border_energy_fraction": res.report.get("border_energy_fraction"),
            "bytes": path.stat().st_size}


def truth_step(folder: Path, scene, path: Path, integrator: str, depth: int, spp: int,
               seed: int) -> tuple[dict, np.ndarray | None]:
    """The room ``scene`` lit by the true source of the dataset ``folder``, in two halves
    seeded ``seed`` + 1 and + 2 (their difference gives its noise), written to ``path``;
    (journal record, float64 mean), or ({"error": …}, None) where the source cannot be
    rendered."""
    path = Path(path)
    t0 = time.perf_counter()
    try:
        a = render_truth(folder, scene, integrator=integrator, spp=spp, max_depth=depth, seed=seed + 1)
        b = render_truth(folder, scene, integrator=integrator, spp=spp, max_depth=depth, seed=seed + 2)
    except ConfigError as e:
        return {"error": str(e)}, None
    mean = 0.5 * (a + b)
    n = float(np.linalg.norm(mean))
    noise = float(np.linalg.norm(a - b) / (2 * n)) if n > 0 else None
    io.write_image(path, mean.astype(np.float32), channel_names=("R", "G", "B"))
    return ({"file": str(path), "seconds": time.perf_counter() - t0, "spp": 2 * spp,
             "noise": noise, "integrator": integrator, "max_depth": depth}, mean)


def render_step(be, model_file, scene, ch: RenderChoice, seed: int, trec: dict, truth) -> dict:
    """The room ``scene`` rendered by back end ``be`` with the model file at the choice
    ``ch``; its time and its error against the ``truth`` render (record ``trec``)."""
    be.last_cpu_s = None
    img, seconds = be.render(load_model(model_file), scene, ch, seed)
    out = {"render_s": seconds, "render_cpu_s": getattr(be, "last_cpu_s", None), "final": True}
    if ch.backend == "gl":
        out["gl_ms_per_frame"] = 1000.0 * seconds
    if truth is None:
        out["render_note"] = f"no truth render: {trec.get('error')}"
        return out
    rel, _ = compare(img, truth)
    tn = trec.get("noise")
    out["room_rel_l2"] = rel
    out["room_truth_noise"] = tn
    if tn is not None and ch.backend == "mitsuba":
        # the model render's own noise, assuming the truth's per-sample variance
        own = tn * math.sqrt(trec["spp"] / ch.spp)
        out["room_noise_floor"] = math.sqrt(tn * tn + own * own)
    elif tn is not None:
        out["room_noise_floor"] = tn      # a GL image has no Monte Carlo noise of its own
    return out


def _plane_pictures(src: str, cols: list[dict], files, folder, png: Path) -> dict:
    """Truth, the base model and each point-sampled model on every truth plane, with their
    signed errors: one PNG (:func:`plots.plot_planes`)."""
    from .plots import plot_planes
    evals = [plane_evaluations(f, folder) for f in files]
    titles = [f"{'base' if ['base', 'base'] in r['memberships'] else r['label']}: {r['grid']}, "
              f"{r.get('images') or '?'} images" for r in cols]
    plot_planes(src, titles, evals, png)
    return {"file": png.name, "columns": titles}


def _remote(fn, *args):
    """``fn(*args)`` in a worker process (its Dr.Jit thread pool sized first)."""
    worker_setup()
    return fn(*args)


def _after(_done, fn, *args):
    """``fn(*args)`` once the steps whose results are ``_done`` have finished."""
    return fn(*args)


def _remote_render(be, model_file, scene, ch, seed, truth, first: bool, _done) -> dict:
    """:func:`render_step` on a worker, ``truth`` being :func:`truth_step`'s (record,
    float64 mean): the mean itself for the point that made it (``first``), else as read
    back from its float32 file."""
    trec, mean = truth
    if mean is not None and not first:
        mean = mean.astype(np.float32).astype(np.float64)
    return render_step(be, model_file, scene, ch, seed, trec, mean)


def eta_text(elapsed: float, durations: list[float], remaining: int) -> str:
    """``elapsed 01:20, ETA 03:00`` (tqdm's interval format): the ETA is the mean time of the
    points computed so far times the ``remaining`` points to compute (journaled points cost
    nothing); ``ETA unknown`` before the first computed point, ``ETA 00:00`` when none remain."""
    from tqdm import tqdm
    if remaining <= 0:
        eta = "ETA 00:00"
    elif not durations:
        eta = "ETA unknown"
    else:
        eta = f"ETA {tqdm.format_interval(statistics.fmean(durations) * remaining)}"
    return f"elapsed {tqdm.format_interval(elapsed)}, {eta}"


def _srgbe_roundtrip(model):
    """The model with its coefficients encoded to signed sRGBE (8-bit RGBA) and decoded
    (what a GPU renderer storing sRGBE textures sees); and the codec's figures."""
    c = np.asarray(model.coefficients, np.float64)
    C = c.shape[-1]
    x = c if C == 3 else np.concatenate([c, np.zeros(c.shape[:-1] + (3 - C,))], axis=-1) if C < 3 else None
    if x is None:
        raise ConfigError(f"sRGBE storage holds at most 3 channels; the model has {C}")
    t0 = time.perf_counter()
    codes = srgbe.encode(x)
    dec = srgbe.decode(codes, np.float64)[..., :C]
    seconds = time.perf_counter() - t0
    n = float(np.linalg.norm(c))
    return (dataclasses.replace(model, coefficients=dec.astype(np.float32)),
            {"seconds": seconds, "bytes": int(codes.nbytes),
             "coefficient_rel_l2": float(np.linalg.norm(dec - c) / n) if n > 0 else 0.0})


def _evaluate(model, path: Path, folder: Path) -> list[dict]:
    """Relative L2 error on every truth plane of the dataset at ``folder`` (the evaluations
    kept beside the model file ``path``, :func:`plane_evaluations`); for an exact model also
    the shift-invariant model's error and its deviation from the exact one."""
    si = model.to_shift_invariant() if model.kind == "exact" else None
    out = []
    for ev in plane_evaluations(path, folder, model):
        rec = {"z": ev.z, "rel_l2": ev.rel_l2, "truth_noise": ev.truth_noise}
        if si is not None:
            ev2 = evaluate_like(si, ev)     # the truth plane ev read, not read again
            rec["si_rel_l2"] = ev2.rel_l2
            rec["si_vs_exact"] = relative_l2(ev2.irradiance, ev.irradiance)
        out.append(rec)
    return out


def _failed_record(point, error: Exception) -> dict:
    """The journal record of a point whose step failed (reported, retried on a rerun)."""
    return {"id": point.id, "source": point.source.name,
            "memberships": [list(m) for m in point.memberships], "failed": str(error), "final": False}


def _point_record(point, cfg, akey, arec, mkey, mrec, rrec, glrec) -> dict:
    g = cfg.grid
    res = (cfg.sensor.n_s, cfg.sensor.n_t) if cfg.sensor is not None else (cfg.screen.n_s, cfg.screen.n_t)
    ch = point.choice
    planes = mrec["planes"]
    errs = [p["rel_l2"] for p in planes]
    acq, proc = arec["acquisition_s"], mrec["processing_s"]
    rend = rrec.get("render_s")
    # CPU seconds (None where a journal from before they were recorded has none)
    acq_cpu, proc_cpu, rend_cpu = arec.get("acquisition_cpu_s"), mrec.get("processing_cpu_s"), rrec.get("render_cpu_s")
    total_cpu = (None if acq_cpu is None or proc_cpu is None or (rend is not None and rend_cpu is None)
                 else acq_cpu + proc_cpu + (rend_cpu or 0.0))
    rec = {
        "id": point.id, "source": point.source.name, "memberships": [list(m) for m in point.memberships],
        "label": point.label,
        "config": str(ch.config or point.source.config), "overrides": arec["overrides"],
        "setup": cfg.setup.kind, "grid": f"{g.n_u}x{g.n_v}", "measures": g.n_u * g.n_v,
        "h_mm": 1e3 * g.h_u, "basis": cfg.filter.basis, "dual_kind": cfg.filter.dual_kind,
        "resolution": f"{res[0]}x{res[1]}", "spp": cfg.simulation.spp,
        "effects": cfg.effects.enabled(), "model": ch.model, "storage": ch.storage,
        "render": ch.render.to_dict(),
        "dataset_key": akey, "model_key": mkey,
        "reused_dataset": arec.get("reused", False), "reused_model": mrec.get("reused", False),
        "acquisition_s": acq, "truth_s": arec.get("truth_s"), "processing_s": proc,
        "evaluation_s": mrec.get("evaluation_s"), "render_s": rend,
        "total_s": acq + proc + (rend or 0.0),
        "acquisition_cpu_s": acq_cpu, "processing_cpu_s": proc_cpu, "render_cpu_s": rend_cpu,
        "total_cpu_s": total_cpu,
        "planes": planes, "plane_error_mean": float(np.mean(errs)) if errs else None,
        "plane_error_max": float(np.max(errs)) if errs else None,
        "si_vs_exact_max": max((p["si_vs_exact"] for p in planes if "si_vs_exact" in p), default=None),
        "room_rel_l2": rrec.get("room_rel_l2"), "room_truth_noise": rrec.get("room_truth_noise"),
        "room_noise_floor": rrec.get("room_noise_floor"), "render_note": rrec.get("render_note"),
        "gl_ms_per_frame": rrec.get("gl_ms_per_frame"), "gl": glrec,
        "codec": mrec.get("codec") or {}, "model_bytes": mrec.get("bytes"),
        "border_energy_fraction": mrec.get("border_energy_fraction"),
        "acquisition_time_estimated": arec.get("time_estimated", False),
        "filter_kind": cfg.filter.kind, "images": arec.get("images"),
        "image_noise": arec.get("image_noise"), "inv_spp": arec.get("inv_spp"),
    }
    return rec


def run_study(study: StudyConfig | str | Path, out, *, work=None, backends=None,
              progress: Callable[[str], None] | None = None, report: bool = True,
              command: str | None = None, strict: bool = False, client=None) -> dict:
    """Run (or resume) a study into ``out`` and write its report; returns
    {"points": records, "files": [written files], "runner": StudyRunner}. ``client``: the
    points run on that Dask cluster (:meth:`StudyRunner.run`)."""
    if not isinstance(study, StudyConfig):
        study = load_study(study)
    runner = StudyRunner(study, out, work=work, backends=backends, progress=progress, strict=strict,
                         client=client)
    records = runner.run()
    files = write_report(study, records, out, runner=runner, command=command) if report else []
    return {"points": records, "files": files, "runner": runner}
