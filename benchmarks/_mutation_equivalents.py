"""Surviving mutmut mutants judged equivalent: (module, mutant) → (its mutated line, why no behaviour differs).

Used by benchmarks/mutation.py; a survivor not listed here counts against the score. The mutated line is checked:
when the code changed and mutmut renumbered, the entry no longer applies and the mutant counts as survived.
"""

_UNREACHABLE = "unreachable branch: feed() caps the encoded length at the longest valid frame, so no body is longer"
_FALSY = "_overflow is only tested for truth; None and False are both false"

EQUIVALENT: dict[tuple[str, str], tuple[str, str]] = {
    ("rig/hardware/_framing.py", "xǁFrameDecoderǁ__init____mutmut_2"): ("self._overflow = None", _FALSY),
    ("rig/hardware/_framing.py", "xǁFrameDecoderǁ_finish__mutmut_3"): ("self._overflow = None", _FALSY),
    ("rig/hardware/_framing.py", "xǁFrameDecoderǁ_finish__mutmut_15"): ("self.overlong = 1", _UNREACHABLE),
    ("rig/hardware/_framing.py", "xǁFrameDecoderǁ_finish__mutmut_16"): ("self.overlong -= 1", _UNREACHABLE),
    ("rig/hardware/_framing.py", "xǁFrameDecoderǁ_finish__mutmut_17"): ("self.overlong += 2", _UNREACHABLE),
}

_ASCII = "codec names are case-insensitive: 'ASCII' is the same codec as 'ascii'"
_FIRST_PIECE = "only [0] of the split is used: the text before the first NUL is the same whatever the maxsplit"
EQUIVALENT.update({
    ("rig/hardware/_messages.py", "xǁDeviceHelloǁfrom_payload__mutmut_46"):
        ('return cls(protocol, build, name.split(b"\\x00", 1)[0].decode("ASCII", "replace"),', _ASCII),
    ("rig/hardware/_messages.py", "xǁDeviceHelloǁfrom_payload__mutmut_40"):
        ('return cls(protocol, build, name.split(b"\\x00", )[0].decode("ascii", "replace"),', _FIRST_PIECE),
    ("rig/hardware/_messages.py", "xǁDeviceHelloǁfrom_payload__mutmut_43"):
        ('return cls(protocol, build, name.split(b"\\x00", 2)[0].decode("ascii", "replace"),', _FIRST_PIECE),
})

# rig/data/_writer.py
_NO_BOOL = "unreachable: no column of the dataset schema (rig/data/_schema.py TABLES) has dtype bool"
_FALSY_BLOCK = "block is only tested for truth; None and False are both false"
_ALL_DONE = "every queued future is done here (waited for just before), so blocking on the oldest changes nothing"
_NAN_GONE = "jsonable() has already replaced every non-finite float by null, so allow_nan is never exercised"
_W = "rig/data/_writer.py"
EQUIVALENT.update({
    (_W, "x_coerce_table__mutmut_66"): ('elif dtype == "XXboolXX":', _NO_BOOL),
    (_W, "x_coerce_table__mutmut_67"): ('elif dtype == "BOOL":', _NO_BOOL),
    (_W, "x_coerce_table__mutmut_68"): ('out[col] = None', _NO_BOOL),
    (_W, "x_coerce_table__mutmut_69"): ('out[col] = values.astype(None)', _NO_BOOL),
    (_W, "x_coerce_table__mutmut_70"): ('out[col] = values.astype("XXbooleanXX")', _NO_BOOL),
    (_W, "x_coerce_table__mutmut_71"): ('out[col] = values.astype("BOOLEAN")', _NO_BOOL),
    (_W, "x__rows_to_arrow__mutmut_45"): ('values = None', _NO_BOOL),
    (_W, "x__rows_to_arrow__mutmut_46"): ('values = [None if (v is None) and False else bool(v) for v in values]', _NO_BOOL),
    (_W, "x__rows_to_arrow__mutmut_47"): ('values = [None if (v is None) or True else bool(v) for v in values]', _NO_BOOL),
    (_W, "x__rows_to_arrow__mutmut_48"): ('values = [None if v is not None else bool(v) for v in values]', _NO_BOOL),
    (_W, "x__rows_to_arrow__mutmut_49"): ('values = [None if v is None else bool(None) for v in values]', _NO_BOOL),
    (_W, "x__rows_to_arrow__mutmut_26"): ('cols["t_utc"] = pa.array(us, type=None).cast(field.type)',
                                          "pyarrow infers int64 for Python ints (null for all-None): the same array"),
    (_W, "x__rows_to_arrow__mutmut_28"): ('cols["t_utc"] = pa.array(us, ).cast(field.type)',
                                          "pyarrow infers int64 for Python ints (null for all-None): the same array"),
    (_W, "x_table_frame__mutmut_6"): ('return coerce_table(name, pd.DataFrame.from_records(rows) if (rows) or True else pd.DataFrame())',
                                      "DataFrame.from_records([]) is the same empty frame (empty RangeIndex) as DataFrame()"),
    (_W, "x__parquet_bytes__mutmut_9"): ('pq.write_table(table, buf, compression="ZSTD")',
                                         "pyarrow's codec names are case-insensitive: ZSTD is zstd"),
    (_W, "xǁDatasetWriterǁ_write_manifest__mutmut_5"): ('data = (json.dumps(jsonable(self.manifest), indent=2, allow_nan=None) + "\\n").encode()', _NAN_GONE),
    (_W, "xǁDatasetWriterǁ_write_manifest__mutmut_8"): ('data = (json.dumps(jsonable(self.manifest), indent=2, ) + "\\n").encode()', _NAN_GONE),
    (_W, "xǁDatasetWriterǁ_write_manifest__mutmut_11"): ('data = (json.dumps(jsonable(self.manifest), indent=2, allow_nan=True) + "\\n").encode()', _NAN_GONE),
    (_W, "xǁDatasetWriterǁ_release_reserve__mutmut_1"): ('(self.path / name).unlink(missing_ok=None)',
                                                        "a missing reserve raises FileNotFoundError, an OSError the except already ignores"),
    (_W, "xǁDatasetWriterǁ_release_reserve__mutmut_3"): ('(self.path / name).unlink(missing_ok=False)',
                                                        "a missing reserve raises FileNotFoundError, an OSError the except already ignores"),
    (_W, "xǁDatasetWriterǁraise_if_failed__mutmut_1"): ('self._prune(block=None)', _FALSY_BLOCK),
    (_W, "xǁDatasetWriterǁsync__mutmut_3"): ('self._prune(block=None)', _FALSY_BLOCK),
    (_W, "xǁDatasetWriterǁsync__mutmut_4"): ('self._prune(block=True)', _ALL_DONE),
    (_W, "xǁDatasetWriterǁ_prune__mutmut_5"): ('block = None', _FALSY_BLOCK),
    (_W, "xǁDatasetWriterǁclose__mutmut_15"): ('self._prune(block=None)', _FALSY_BLOCK),
    (_W, "xǁDatasetWriterǁclose__mutmut_16"): ('self._prune(block=True)', "both pools were shut down with wait=True just before: every queued future is done"),
    (_W, "xǁDatasetWriterǁ__init____mutmut_97"): ('self._closed = None', "_closed is only tested for truth; None and False are both false"),
    (_W, "xǁDatasetWriterǁ__init____mutmut_93"): ('self._last_flush_run = run_clock() if run_clock is not None else 1.0',
                                                 "read only when a run clock is given; without one the value is never used"),
})

# rig/data/_reader.py
_R = "rig/data/_reader.py"
_F64 = "the column is float64 already (coerce_table made it so): to_numpy gives the same array"
_REFUSED = "a NaN or empty image name then reaches image_path, which refuses it too (it is not a file in frames/)"
EQUIVALENT.update({
    (_R, "xǁDatasetǁ_read_table__mutmut_42"): ("return table_frame(name, None)",
                                             "table_frame treats None like [] (both falsy): the same empty table"),
    (_R, "xǁDatasetǁ_read_table__mutmut_88"): ('df = df.sort_values(key, kind="STABLE").drop_duplicates(key, keep="last")',
                                             "numpy takes the sort kind case-insensitively: STABLE is the stable sort"),
    (_R, "xǁDatasetǁ_read_table__mutmut_102"): ('df = df.sort_values("t_s", kind="STABLE")',
                                             "numpy takes the sort kind case-insensitively: STABLE is the stable sort"),
    (_R, "xǁDatasetǁ_read_table__mutmut_106"): ('bad = ~np.isfinite(df["t_s"].to_numpy(dtype=None))', _F64),
    (_R, "xǁDatasetǁ_check_frames__mutmut_8"): ("values = df[col].to_numpy(dtype=None)", _F64),
    (_R, "xǁDatasetǁ_check_frames__mutmut_17"): ("df.loc[impossible, col] = None",
                                               "None assigned into a float64 column is stored as NaN"),
    (_R, "xǁDatasetǁ_check_orphans__mutmut_6"): ('named = set(df["image"].dropna().astype(str)) if (len(df)) or True else set()',
                                               "an empty table's image column gives the same empty set"),
    (_R, "xǁDatasetǁ_image_path__mutmut_16"): ("if rel is None or pd.isna(rel) and not rel:", _REFUSED),
    (_R, "xǁDatasetǁ_image_path__mutmut_17"): ("if rel is None and pd.isna(rel) or not rel:", _REFUSED),
    (_R, "xǁDatasetǁread_image__mutmut_5"): ("return read_image_file(path, None, expected_size=self._expected_image_size())",
                                           "read_image_file's flags default (None) is cv2.IMREAD_COLOR"),
    (_R, "xǁDatasetǁread_image__mutmut_8"): ("return read_image_file(path, expected_size=self._expected_image_size())",
                                           "read_image_file's flags default (None) is cv2.IMREAD_COLOR"),
    (_R, "x_open_dataset__mutmut_12"): ('manifest = read_data(manifest_path, DatasetError, None, "manifest")',
                                       "read_data reads JSON by the .json suffix of manifest.json"),
})

_NOTHING = ("a column of nothing: whatever index or dtype its Series of None has, aligned into the table and "
            "converted it is all missing values")
_NEVER_IN = ("unreachable: when _failure is set the try block raises it, so its text is already in problems and "
             "this insert never runs")
_CAST = "pa.table(cols, schema=schema) casts each inferred array to its field's type: the same table"
_EMPTY_OUT = "the output directory is absent or empty (checked just before), so none of its subdirectories exists"
EQUIVALENT.update({
    (_W, "x_coerce_table__mutmut_2"): ("out = pd.DataFrame(index=None)",
                                       "the first column assigned gives the empty frame its index, the input's"),
    (_W, "x_coerce_table__mutmut_7"): ("values = df[col] if col in df.columns else pd.Series(None, index=df.index, dtype=object)", _NOTHING),
    (_W, "x_coerce_table__mutmut_8"): ("values = df[col] if col in df.columns else pd.Series([None] * len(df), index=None, dtype=object)", _NOTHING),
    (_W, "x_coerce_table__mutmut_9"): ("values = df[col] if col in df.columns else pd.Series([None] * len(df), index=df.index, dtype=None)", _NOTHING),
    (_W, "x_coerce_table__mutmut_10"): ("values = df[col] if col in df.columns else pd.Series(index=df.index, dtype=object)", _NOTHING),
    (_W, "x_coerce_table__mutmut_11"): ("values = df[col] if col in df.columns else pd.Series([None] * len(df), dtype=object)", _NOTHING),
    (_W, "x_coerce_table__mutmut_12"): ("values = df[col] if col in df.columns else pd.Series([None] * len(df), index=df.index, )", _NOTHING),
    (_W, "x_coerce_table__mutmut_27"): ("out[col] = pd.Series([name_list(v) for v in values], index=df.index, dtype=None)",
                                        "a Series of lists is object dtype anyway"),
    (_W, "x_coerce_table__mutmut_30"): ("out[col] = pd.Series([name_list(v) for v in values], index=df.index, )",
                                        "a Series of lists is object dtype anyway"),
    (_W, "x_coerce_table__mutmut_47"): ('out[col] = pd.to_datetime(values, utc=True, errors="coerce").astype("datetime64[us, utc]")',
                                        "pandas reads the time zone name case-insensitively: utc is UTC (same dtype)"),
    (_W, "x_coerce_table__mutmut_73"): ('out[col] = pd.to_numeric(values, errors="coerce").astype(None)',
                                        "numpy's dtype(None) is float64"),
    (_W, "x__rows_to_arrow__mutmut_57"): ("cols[field.name] = pa.array(values, type=None)", _CAST),
    (_W, "x__rows_to_arrow__mutmut_59"): ("cols[field.name] = pa.array(values, )", _CAST),
    (_W, "xǁDatasetWriterǁ__init____mutmut_16"): ("(self.path / sub).mkdir(parents=True, exist_ok=None)", _EMPTY_OUT),
    (_W, "xǁDatasetWriterǁ__init____mutmut_18"): ("(self.path / sub).mkdir(parents=True, )", _EMPTY_OUT),
    (_W, "xǁDatasetWriterǁ__init____mutmut_21"): ("(self.path / sub).mkdir(parents=True, exist_ok=False)", _EMPTY_OUT),
    (_W, "xǁDatasetWriterǁclose__mutmut_33"): ("problems.insert(None, str(self._failure))", _NEVER_IN),
    (_W, "xǁDatasetWriterǁclose__mutmut_34"): ("problems.insert(0, None)", _NEVER_IN),
    (_W, "xǁDatasetWriterǁclose__mutmut_35"): ("problems.insert(str(self._failure))", _NEVER_IN),
    (_W, "xǁDatasetWriterǁclose__mutmut_36"): ("problems.insert(0, )", _NEVER_IN),
    (_W, "xǁDatasetWriterǁclose__mutmut_37"): ("problems.insert(1, str(self._failure))", _NEVER_IN),
    (_W, "xǁDatasetWriterǁclose__mutmut_38"): ("problems.insert(0, str(None))", _NEVER_IN),
    (_W, "xǁDatasetWriterǁclose__mutmut_85"): ("log.error(exc)",
                                              "logging formats a lone exception object as str(exc): the same line as '%s' % exc"),
})

_REINDEXED = ("the index is dropped (reset_index) before the table is returned, and nothing in between aligns on it: "
              "coerce_table reuses the same index object, the masks are positional")
EQUIVALENT.update({
    (_R, "xǁDatasetǁ_read_table__mutmut_47"): ("df = pd.concat(pieces, ignore_index=None)", _REINDEXED),
    (_R, "xǁDatasetǁ_read_table__mutmut_49"): ("df = pd.concat(pieces, )", _REINDEXED),
    (_R, "xǁDatasetǁ_read_table__mutmut_50"): ("df = pd.concat(pieces, ignore_index=False)", _REINDEXED),
})

# rig/analysis/_backlash.py
_B = "rig/analysis/_backlash.py"
_THREE = ("with exactly 3 frames a side no bin can hold all 3 (the bins end before the side's last frame, "
          "x < hi), so the later 'no filled bin' return gives the same empty result")
EQUIVALENT.update({
    (_B, "x_curve_gap__mutmut_42"): ("if ext.sum() <= MIN_FRAMES_PER_SIDE or ret.sum() < MIN_FRAMES_PER_SIDE:", _THREE),
    (_B, "x_curve_gap__mutmut_43"): ("if ext.sum() < MIN_FRAMES_PER_SIDE or ret.sum() <= MIN_FRAMES_PER_SIDE:", _THREE),
    (_B, "x_curve_gap__mutmut_61"): ("if not span >= 0:",
                                     "a zero span gives bins of zero width that hold no frame: the same empty result"),
})
_DIR0 = "frames with direction 0 are already out of m (direction != 0): >= 0 / <= 0 / < 1 select the same frames"
EQUIVALENT.update({
    (_B, "x_curve_gap__mutmut_22"): ("ext, ret = m & (direction >= 0), m & (direction < 0)", _DIR0),
    (_B, "x_curve_gap__mutmut_25"): ("ext, ret = m & (direction > 0), m & (direction <= 0)", _DIR0),
    (_B, "x_curve_gap__mutmut_26"): ("ext, ret = m & (direction > 0), m & (direction < 1)",
                                     "direction is -1, 0 or +1 and 0 is already out of m: < 1 selects the same frames as < 0"),
    (_B, "x_curve_gap__mutmut_74"): ("bins = int(max(4, min(bins, min(ext.sum(), ret.sum()) / (3 * MIN_FRAMES_PER_SIDE))))",
                                     "int() truncates the positive quotient as // does"),
})

# rig/analysis/_compare.py
_C = "rig/analysis/_compare.py"
_ERRSTATE = "np.errstate only silences floating-point warnings: the values are the same"
EQUIVALENT.update({
    (_C, "x_stroke_velocity__mutmut_23"): ('with np.errstate(invalid=None, divide="ignore"):', _ERRSTATE),
    (_C, "x_stroke_velocity__mutmut_24"): ('with np.errstate(invalid="ignore", divide=None):', _ERRSTATE),
    (_C, "x_stroke_velocity__mutmut_25"): ('with np.errstate(divide="ignore"):', _ERRSTATE),
    (_C, "x_stroke_velocity__mutmut_26"): ('with np.errstate(invalid="ignore", ):', _ERRSTATE),
    (_C, "x_stroke_velocity__mutmut_51"): ("return np.nan_to_num(v, posinf=0.0, neginf=0.0)",
                                          "nan_to_num's default for nan is 0.0"),
})

# rig/run/_compare.py
_RC = "rig/run/_compare.py"
EQUIVALENT.update({
    (_RC, "x_model_pose__mutmut_10"): ("pose = forward(design, math.radians(theta1_deg), check=None)",
                                       "forward only tests `if check:`; None is falsy like False"),
    (_RC, "x_run_summary__mutmut_67"): ('sel = (frames["phase"] == phase).fillna(False).to_numpy(None)   '
                                        '# a "string" column\'s <NA>: no phase',
                                        "after fillna(False) the mask holds no <NA>: to_numpy(None) gives the same "
                                        "numpy bool array (object or 'string' phase column alike)"),
})

# rig/analysis/_identify.py
_ID = "rig/analysis/_identify.py"
_PARTITION = ("the pose-group labels only partition the frames: {}, one label per (θ1 bin, direction) as before, "
              "so the same groups")
EQUIVALENT.update({
    (_ID, "x_identify__mutmut_89"): ("prior_centre = np.where(has_prior, p0, 1.0)",
                                     "prior_centre is read only through [has_prior], which drops the play widths' "
                                     "entries this value fills"),
    (_ID, "x_identify__mutmut_119"): ("if r.size >= MAX_FIT_FRAMES:   # evenly subsampled: the CI honestly reflects "
                                      "the frames actually used",
                                      "at exactly MAX_FIT_FRAMES frames linspace(0, n - 1, n).astype(int) is every "
                                      "frame in order: the same frames"),
    (_ID, "x_identify__mutmut_156"): ('sgn = df["direction"].to_numpy().astype(None)[r]',
                                      "astype(None) is float64, as astype(float)"),
    (_ID, "x_identify__mutmut_179"): ("edges = np.linspace(np.nanmin(th1m), np.nanmax(th1m), POSE_BINS + 1) if r.size "
                                      "else np.zeros(3)",
                                      "these edges are used only when no frame is left: np.digitize of an empty array "
                                      "is empty whatever the edges"),
    (_ID, "x_identify__mutmut_181"): ("pose_groups = np.digitize(th1m, edges[1:-1]) * 2 - (sgn > 0)",
                                      _PARTITION.format("2·bin − (s > 0)")),
    (_ID, "x_identify__mutmut_190"): ("pose_groups = np.digitize(th1m, edges[1:-1]) * 3 + (sgn > 0)",
                                      _PARTITION.format("3·bin + (s > 0)")),
    (_ID, "x_identify__mutmut_305"): ('res = ""',
                                      "the initial res is never read: the refit loop (range(4), at least once) "
                                      "assigns it first"),
    (_ID, "x_residual_inflation__mutmut_28"): ("if denom < 0:",
                                              "a zero-variance channel then gives NaN autocorrelations and "
                                              "max(worst, NaN) keeps worst; its design effect is 1 (no spread "
                                              "within groups): the same result"),
    (_ID, "x__design_effect__mutmut_32"): ("if not (within > 0 and between >= 0):",
                                           "between = 0 gives ICC 0, and 1 + (m - 1)·0 is the same 1.0"),
    (_ID, "x__design_effect__mutmut_40"): ("icc = min(2.0, between / (between + within))",
                                           "with within > 0 and between > 0 the ICC is below 1: neither clip applies"),
    (_ID, "x_identify__mutmut_411"): ("_, sv, vt = np.linalg.svd(jd, full_matrices=None)",
                                      "numpy's svd only tests `if full_matrices:`; None is falsy like False"),
})
