"""The spec's defaults reach the browser from one place: the launch form's spec inputs and the
comparison page's facts are built from GET /api/spec/schema (ExperimentSpec's own schema), not
from values typed in the page's scripts. Checked twice: the served schema as it is (the form shows
the library's defaults), and a schema with every default, bound and choice changed on the way to
the page (the form shows and submits those; a value typed in a script would not follow)."""
from __future__ import annotations

import json

from crossview.train.spec import spec_json_schema
from tests.server.rigdata import loaded_rig, write_synth_rig
from tests.web.conftest import shot

# The spec fields the launch form sets for every cell of a comparison.
FORM_FIELDS = ["lambda_s", "lambda_p", "preset", "input_size", "iterations", "seed"]


def form_inputs(page) -> dict[str, dict]:
    """Every spec input of the launch form: its value, bounds, step and (a select's) options."""
    return page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('form.launch .row [name]')]
      .map((el) => [el.name, {value: el.value, min: el.getAttribute('min'), step: el.getAttribute('step'),
                              options: el.tagName === 'SELECT' ? [...el.options].map((o) => o.value) : null}]))""")


def expected_inputs(schema: dict) -> dict[str, dict]:
    """What the form must show for ``schema``: each field's default, its lower bound, its choices."""
    out = {}
    for name in FORM_FIELDS:
        prop = schema["properties"][name]
        if "enum" in prop:
            out[name] = {"value": prop["default"], "min": None, "step": None, "options": prop["enum"]}
            continue
        integer = prop["type"] == "integer"
        low = prop.get("minimum", prop["exclusiveMinimum"] + 1 if integer and "exclusiveMinimum" in prop else None)
        out[name] = {"value": prop["default"], "min": None if low is None else str(low),
                     "step": "1" if integer else "any", "options": None}
    return out


def as_shown(inputs: dict[str, dict], schema: dict) -> dict[str, dict]:
    """The form's values read as the schema's types (a number input's value is text)."""
    def value(name, text):
        kind = schema["properties"][name].get("type")
        return int(text) if kind == "integer" else float(text) if kind == "number" else text
    return {name: {**shown, "value": value(name, shown["value"])} for name, shown in inputs.items()}


def changed(schema: dict) -> dict:
    """``schema`` with every default of the form's fields changed, their bounds moved and the
    preset's choices reordered with another default; the integers' lower bounds raised by one."""
    out = json.loads(json.dumps(schema))
    for name in FORM_FIELDS:
        prop = out["properties"][name]
        if "enum" in prop:
            prop["enum"] = list(reversed(prop["enum"]))
            prop["default"] = next(v for v in prop["enum"] if v != prop["default"])
        else:
            prop["default"] = prop["default"] * 2 + (1 if prop["type"] == "integer" else 0.25)
            if "minimum" in prop and prop["type"] == "integer":
                prop["minimum"] += 1
    return out


def test_the_launch_form_and_the_comparison_page_take_the_spec_defaults_from_the_schema(service, page, tmp_path):
    served = service.api.get("/api/spec/schema").json()
    assert served == spec_json_schema()  # the server serves what the library says
    rig = loaded_rig(service.api, write_synth_rig(tmp_path / "rig"), name="defaults")

    # The schema as served: the form's spec inputs are exactly the library's defaults and bounds.
    page.goto(f"{service.url}/#/compare/new")
    page.wait_for_selector("form.launch .row [name='seed']")
    shown = form_inputs(page)
    assert sorted(shown) == sorted(FORM_FIELDS)
    assert as_shown(shown, served) == expected_inputs(served)
    assert shown["preset"]["value"] == "small" and shown["iterations"]["value"] == "2000"  # docs/spec.md
    shot(page, "20-launch-defaults-from-schema")

    # A comparison that leaves every field out: its page says the spec's preset and iterations.
    reply = service.api.post("/api/comparisons", json={"rig": str(rig["id"]), "methods": ["no_aug"], "labeled": [1],
                                                       "base_spec": {}})
    assert reply.status_code == 201, reply.text
    comparison = reply.json()
    page.goto(f"{service.url}/#/comparisons/{comparison['id']}")
    page.wait_for_selector("main[data-loaded] #runs-table tbody tr")
    facts = page.inner_text("p.facts")
    assert f"{served['properties']['preset']['default']} preset, {served['properties']['iterations']['default']} " \
           "iterations" in facts, facts
    shot(page, "22-comparison-facts-from-schema")

    # The same pages given another schema: every value, bound and choice follows it.
    other = changed(served)
    page.route("**/api/spec/schema", lambda route: route.fulfill(json=other))
    page.goto(f"{service.url}/#/compare/new")
    page.reload()  # a new document: the page fetches the schema again (it keeps it while the document lives)
    page.wait_for_selector("form.launch .row [name='seed']")
    shown = form_inputs(page)
    assert as_shown(shown, other) == expected_inputs(other)
    assert all(as_shown(shown, other)[n]["value"] != served["properties"][n]["default"] for n in FORM_FIELDS)
    shot(page, "21-launch-defaults-from-another-schema")
    # What the form submits is what it shows: the base spec holds the other schema's defaults.
    with page.expect_request(lambda r: r.url.endswith("/api/comparisons") and r.method == "POST") as sent:
        page.click("form.launch button[type=submit]")
    # (and the model's choice, its default too; no init: "Start from" is "nothing" by default)
    assert json.loads(sent.value.post_data)["base_spec"] == {
        **{n: other["properties"][n]["default"] for n in FORM_FIELDS}, "model": other["properties"]["model"]["default"]}

    page.goto(f"{service.url}/#/comparisons/{comparison['id']}")
    page.wait_for_selector("main[data-loaded] #runs-table tbody tr")
    iterations = other["properties"]["iterations"]["default"]
    assert f"{other['properties']['preset']['default']} preset, {iterations} iterations" in page.inner_text("p.facts")
    assert page.inner_text("#runs-table tbody tr td:nth-child(6)") == f"0 / {iterations}"
