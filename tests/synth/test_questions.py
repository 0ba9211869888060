"""Every written answer agrees with the scene graph, recomputed here from scene_graph.json alone."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import pytest

WORDS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
         "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen"]
SPLITS = ("train", "val")


def _singular(plural: str) -> str:
    return plural[:-2] if plural.endswith("xes") else plural[:-1]


class Graph:
    """One scene graph with the lookups the checks need."""

    def __init__(self, data: dict):
        self.room = data["room"]["size"]
        self.objects = data["objects"]
        self.by_id = {o["id"]: o for o in self.objects}

    def with_label(self, label: str) -> list[dict]:
        return [o for o in self.objects if o["label"] == label]

    def by_name(self, name: str) -> dict:
        """The one object called `name` ("table" or "red chair"); fails when not exactly one."""
        hits = [o for o in self.objects
                if name == o["label"] and len(self.with_label(o["label"])) == 1
                or name == f"{o['color']} {o['label']}"
                and sum(p["color"] == o["color"] for p in self.with_label(o["label"])) == 1]
        assert len(hits) == 1, name
        return hits[0]

    def by_placeholder(self, ref: str) -> dict:
        label, obj_id = re.fullmatch(r"<(.+)-(\d+)-IMG>", ref).groups()
        obj = self.by_id[int(obj_id)]
        assert obj["label"] == label
        return obj

    def on_top_of(self, obj: dict) -> dict:
        (top,) = [o for o in self.objects if o["on_top_of"] == obj["id"]]
        return top

    def next_to_label(self, obj: dict) -> str:
        """Nearest other label by floor distance; it must beat every other label by 0.7x."""
        best: dict[str, float] = {}
        for o in self.objects:
            if obj["id"] in (o["id"], o["on_top_of"]) or o["id"] == obj["on_top_of"]:
                continue
            d = math.dist(obj["center"][:2], o["center"][:2])
            best[o["label"]] = min(d, best.get(o["label"], math.inf))
        ranked = sorted(best.items(), key=lambda kv: kv[1])
        assert len(ranked) == 1 or ranked[0][1] < 0.7 * ranked[1][1]
        return ranked[0][0]


class Agent:
    def __init__(self, x: float, y: float, yaw: float):
        self.x, self.y, self.yaw = x, y, yaw

    def bearing(self, obj: dict) -> float:
        """Degrees clockwise from the facing direction (z up: clockwise seen from above)."""
        angle = math.atan2(obj["center"][1] - self.y, obj["center"][0] - self.x)
        return (math.degrees(self.yaw - angle) + 180.0) % 360.0 - 180.0

    def distance(self, obj: dict) -> float:
        return math.dist((self.x, self.y), obj["center"][:2])


def _room_type(graph: Graph) -> str:
    for label, kind in (("bed", "bedroom"), ("sofa", "living room"), ("desk", "office"),
                        ("table", "dining room")):
        if graph.with_label(label):
            return kind
    return "storage room"


def check(question: str, answer: str, graph: Graph, agent: Agent | None,
          ref: Callable[[str], dict], number: Callable[[int], str]) -> None:
    """Recompute the answer of any template; an unknown question fails."""
    R = r"the (.+?)"
    if m := re.fullmatch(rf"What color is {R}( in front of me)?\?", question):
        obj = ref(m[1])
        assert len(graph.with_label(obj["label"])) == 1 or "IMG" in m[1]
        if m[2]:
            assert abs(agent.bearing(obj)) < 0.5
        assert answer == obj["color"]
    elif m := re.fullmatch(r"How many (.+) are (in the room|behind me)\?", question):
        objs = graph.with_label(_singular(m[1]))
        if m[2] == "behind me":
            assert all(abs(abs(agent.bearing(o)) - 90) >= 20 for o in objs)
            objs = [o for o in objs if abs(agent.bearing(o)) > 90]
        assert answer == number(len(objs))
    elif m := re.fullmatch(r"Is there an? (\w+) (.+) in the room\?", question):
        present = any(o["color"] == m[1] for o in graph.with_label(m[2]))
        assert answer == ("yes" if present else "no")
    elif m := re.fullmatch(rf"What is on top of {R}( next to me)?\?", question):
        obj = ref(m[1])
        if m[2]:
            assert agent.distance(obj) < 2.0
        assert answer == graph.on_top_of(obj)["label"]
    elif m := re.fullmatch(rf"What is {R} standing on\?", question):
        assert answer == graph.by_id[ref(m[1])["on_top_of"]]["label"]
    elif m := re.fullmatch(rf"What is next to {R}\?", question):
        assert answer == graph.next_to_label(ref(m[1]))
    elif m := re.fullmatch(rf"Is {R} on my left or on my right\?", question):
        bearing = agent.bearing(ref(m[1]))
        assert 35 <= abs(bearing) <= 145 and answer == ("right" if bearing > 0 else "left")
    elif m := re.fullmatch(rf"Which way should I turn to face {R}\?", question):
        bearing = agent.bearing(ref(m[1]))
        if answer == "back":
            assert abs(bearing) >= 160
        else:
            assert 35 <= abs(bearing) <= 145 and answer == ("right" if bearing > 0 else "left")
    elif m := re.fullmatch(rf"Which is closer to me, {R} or {R}\?", question):
        a, b = ref(m[1]), ref(m[2])
        near = a if agent.distance(a) < agent.distance(b) else b
        assert abs(agent.distance(a) - agent.distance(b)) >= 0.6
        assert graph.by_name(answer) is near
    elif m := re.fullmatch(r"What is the object at my (\d+) o'clock\?", question):
        aim = int(m[1]) % 12 * 30
        off = {o["id"]: abs((agent.bearing(o) - aim + 180) % 360 - 180) for o in graph.objects}
        near = [i for i, d in off.items() if d < 25]
        assert len(near) == 1 and off[near[0]] <= 10
        assert answer == graph.by_id[near[0]]["label"]
    elif m := re.fullmatch(r"Which object in this room can I (.+)\?", question):
        verbs = {"sleep on": "bed", "throw trash into": "trash can", "turn on for light": "lamp",
                 "play catch with": "ball", "store clothes in": "cabinet"}
        assert answer == verbs[m[1]] and graph.with_label(answer)
    elif m := re.fullmatch(rf"Describe {R}\.", question):
        obj = ref(m[1])
        assert re.match(rf"an? {obj['color']} {obj['label']}", answer)
    elif question == "What type of room is this?":
        assert answer == _room_type(graph)
    else:
        pytest.fail(f"no check for {question!r}")


@pytest.fixture(scope="module")
def graphs(small_run: Path, read_json) -> dict[str, Graph]:
    return {d.name: Graph(read_json(d / "scene_graph.json"))
            for d in (small_run / "scenes").iterdir()}


def test_scanqa(small_run: Path, graphs: dict[str, Graph], read_json) -> None:
    for split in SPLITS:
        records = read_json(small_run / "qa" / f"ScanQA_v1.0_{split}.json")
        assert records and len({r["question_id"] for r in records}) == len(records)
        for r in records:
            assert set(r) == {"answers", "object_ids", "object_names", "question",
                              "question_id", "scene_id"}
            graph = graphs[r["scene_id"]]
            assert re.fullmatch(rf"{split}-{r['scene_id'][:-3]}-\d+", r["question_id"])
            assert r["object_names"] == [graph.by_id[i]["label"] for i in r["object_ids"]]
            assert all(a == a.lower() for a in r["answers"])
            check(r["question"], r["answers"][0], graph, None, graph.by_name, str)


def test_sqa3d(small_run: Path, graphs: dict[str, Graph], read_json) -> None:
    for split in SPLITS:
        qfile = read_json(small_run / "qa" / f"v1_balanced_questions_{split}_scannetv2.json")
        afile = read_json(small_run / "qa" / f"v1_balanced_sqa_annotations_{split}_scannetv2.json")
        assert set(qfile) == {"info", "license", "data_type", "data_subtype", "task_type",
                              "questions"}
        assert set(afile) == {"info", "license", "data_type", "data_subtype", "annotations"}
        assert (qfile["data_type"], qfile["data_subtype"]) == ("scannet", "v2")
        annotations = {a["question_id"]: a for a in afile["annotations"]}
        assert qfile["questions"] and len(annotations) == len(qfile["questions"])
        for q in qfile["questions"]:
            a = annotations[q["question_id"]]
            graph = graphs[q["scene_id"]]
            assert a["scene_id"] == q["scene_id"] and isinstance(q["question_id"], int)
            assert (a["question_type"], a["answer_type"]) == ("N/A", "other")
            assert len(q["alternative_situation"]) == 2
            rot = a["rotation"]
            assert rot["_x"] == rot["_y"] == 0.0
            yaw = 2 * math.atan2(rot["_z"], rot["_w"])
            agent = Agent(a["position"]["x"], a["position"]["y"], yaw)
            m = re.fullmatch(r"I am standing by the (\w+) (.+?) facing the (.+)\.", q["situation"])
            anchor, target = graph.by_name(f"{m[1]} {m[2]}"), graph.by_name(m[3])
            assert agent.distance(anchor) < 2.0 and abs(agent.bearing(target)) < 0.5
            (answer,) = a["answers"]
            assert answer["answer_confidence"] == "yes" and answer["answer_id"] == 1
            check(q["question"], answer["answer"], graph, agent, graph.by_name, WORDS.__getitem__)


def test_msqa(small_run: Path, graphs: dict[str, Graph], read_json) -> None:
    types = set()
    for split in SPLITS:
        records = read_json(small_run / "qa" / f"msqa_scannet_{split}.json")
        assert [r["index"] for r in records] == list(range(len(records)))
        for r in records:
            graph = graphs[r["scan_id"]]
            for placeholder in re.findall(r"<[^<>]+-\d+-IMG>", r["situation"]):
                graph.by_placeholder(placeholder)
            fx, fy, fz = r["orientation"]
            assert abs(math.hypot(fx, fy) - 1) < 1e-5 and fz == 0
            agent = Agent(r["location"][0], r["location"][1], math.atan2(fy, fx))
            check(r["question"], r["answers"][0], graph, agent, graph.by_placeholder,
                  WORDS.__getitem__)
            types.add(r["type"])
    assert types <= {"counting", "existence", "attribute", "spatial relationship", "navigation",
                     "refer", "affordance", "description", "room type"}
    assert len(types) >= 6
