"""Write the HTML template `dvc plots show` fills, with Vega, Vega-Lite and Vega-Embed inlined.

DVC's own page loads the three libraries from a CDN, so offline it is a blank page. This
template holds them (the bundle vl-convert-python ships) and leaves out DVC's `{scripts}`
placeholder, which is where DVC would put its CDN <script> tags. `.dvc/config` names the
tracked result (`plots.html_template`), so a plain `dvc plots show` draws offline.

    python benchmarks/plots_template.py                  # -> .dvc/plots_template.html
    python benchmarks/plots_template.py --out FILE
"""

from __future__ import annotations

import argparse
from pathlib import Path

import vl_convert

OUT = Path(".dvc/plots_template.html")
VEGA_LITE = "5.21"  # DVC's plot templates are Vega-Lite v5 specs: its newest bundled v5
PLACEHOLDERS = ("{plot_divs}", "{scripts}", "{refresh_tag}")  # DVC replaces each, anywhere
PAGE = """<!DOCTYPE html>
<html>
<head>
    {refresh_tag}
    <title>DVC Plot</title>
    <!-- {versions}, inlined by benchmarks/plots_template.py: no network needed -->
    <script type="text/javascript">
{bundle}
    </script>
    <style>
        table {
            border-spacing: 15px;
        }
    </style>
</head>
<body>
    {plot_divs}
</body>
</html>
"""


def bundle() -> str:
    """The three libraries as one classic script that sets window.vega, vegaLite, vegaEmbed."""
    js = vl_convert.javascript_bundle(vl_version=VEGA_LITE)
    clashes = [p for p in PLACEHOLDERS if p in js]
    if clashes:
        raise ValueError(f"the bundle holds DVC placeholders {clashes}: DVC would rewrite it")
    return js.replace("</script", "<\\/script")  # the HTML parser would end the tag there


def versions() -> str:
    """The bundled libraries' versions, for the page's comment."""
    return (
        f"vega {vl_convert.get_vega_version()}, vega-lite {VEGA_LITE}, vega-embed "
        f"{vl_convert.get_vega_embed_version()} (vl-convert-python {vl_convert.__version__})"
    )


def template() -> str:
    """The whole template: DVC's page layout with the bundle in place of `{scripts}`."""
    return PAGE.replace("{versions}", versions()).replace("{bundle}", bundle())  # bundle last


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help="where the template is written")
    out = parser.parse_args().out
    out.write_text(template(), encoding="utf-8")
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): {versions()}")


if __name__ == "__main__":
    main()
