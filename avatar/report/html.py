"""Small HTML building blocks for the reports: escaped text, tables from data frames, embedded PNGs."""

import base64
import html
import math

import cv2
import numpy as np
import pandas as pd

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto; max-width: 1400px;
       color: #222; padding: 0 1em; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f2f2f2; } td.text, th.text { text-align: left; } table.aggregate, table.subjects { font-size: 0.78em; } table.aggregate th, table.aggregate td { padding: 0.2em 0.35em; }
.warning { background: #fff3cd; border: 1px solid #e0b400; padding: 0.6em 1em; margin: 0.8em 0; border-radius: 4px; }
.note { color: #555; font-size: 0.9em; }
figure { display: inline-block; margin: 0.3em; text-align: center; vertical-align: top; }
figcaption { font-size: 0.8em; color: #444; }
img { max-width: 100%; image-rendering: auto; }
.scroll { overflow-x: auto; }
img.frame { height: 220px; width: auto; max-width: none; image-rendering: pixelated; }
figure:has(img.strip) { display: block; }
img.strip { width: 100%; height: auto; border: 1px solid #ddd; }
.videos video { height: 256px; margin: 0.3em; border: 1px solid #ddd; }
details { margin: 0.3em 0; font-size: 0.85em; } pre { white-space: pre-wrap; background: #f7f7f7; padding: 0.5em; }
"""


def esc(text) -> str:
    return html.escape(str(text))


def fmt(value) -> str:
    """Numbers with 4 significant digits, integers as they are, empty for NaN/None."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.4g}"
    return str(value)


def link(href: str, text: str) -> str:
    return f'<a href="{esc(href)}">{esc(text)}</a>'


def table(df: pd.DataFrame, cls: str = "", raw: tuple = (), numbers: tuple = ()) -> str:
    """An HTML table of `df` (header = columns, breakable after underscores); text columns left-aligned
    except `numbers` (formatted numbers as text); `raw` columns hold HTML."""
    text_cols = {c for c in df.columns if not pd.api.types.is_numeric_dtype(df[c]) and c not in numbers}

    def name(c):
        return esc(c).replace("_", "_<wbr>")

    head = "".join(f'<th class="text">{name(c)}</th>' if c in text_cols else f"<th>{name(c)}</th>" for c in df.columns)
    rows = []
    for rec in df.itertuples(index=False):
        cells = "".join(
            f'<td class="text">{v if c in raw else esc(fmt(v))}</td>' if c in text_cols else f"<td>{esc(fmt(v))}</td>"
            for c, v in zip(df.columns, rec)
        )
        rows.append(f"<tr>{cells}</tr>")
    return (f'<div class="scroll"><table class="{cls}"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table></div>')


def png_uri(rgb: np.ndarray) -> str:
    """uint8 RGB [H,W,3] -> a data: URI of its PNG."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError("png_uri: PNG encoding failed")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def figure(rgb: np.ndarray, caption: str = "", alt: str = "", cls: str = "") -> str:
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    c = f' class="{cls}"' if cls else ""
    return f'<figure><img{c} src="{png_uri(rgb)}" alt="{esc(alt or caption)}">{cap}</figure>'


def warning(text: str) -> str:
    return f'<div class="warning">{esc(text)}</div>'


def page(title: str, body: str) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>'
            f"<style>{STYLE}</style></head><body>\n{body}\n</body></html>\n")
