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

# rig/vision/_identify.py
_I = "rig/vision/_identify.py"
_TOL_DTYPE = ("tol is a float or a float64 array (the detector: identity_tol_mm, or uncalibrated_tol x the lengths), "
              "which asarray keeps as is; an int tolerance gives the same sums and quotients")
_IDS_WRITTEN = ("best['ids'] is always written before it is read: the all-missing chain is always searched (nothing "
                "is pruned while best['cost'] is inf) and reaches the end at a finite cost (no lone marker, no bend)")
_PTS_DTYPE = ("the points (float64 from the detector) are only differenced, hypot-ed and multiplied: an int array "
              "gives the same values (exact below 2**53)")
_EXTRA_UNREAD = ("extra_tol is read only when last_pt is set; with last_pt None the next named marker passes 0.0 and a "
                 "missing one passes last_pt None on, so this value is never read")
EQUIVALENT.update({
    (_I, "x__assign__mutmut_8"): ("tols = np.broadcast_to(np.asarray(tol, None), (3,))", _TOL_DTYPE),
    (_I, "x__assign__mutmut_10"): ("tols = np.broadcast_to(np.asarray(tol, ), (3,))", _TOL_DTYPE),
    (_I, "x__assign__mutmut_15"): ('best = {"cost": np.inf, "XXidsXX": {}}', _IDS_WRITTEN),
    (_I, "x__assign__mutmut_16"): ('best = {"cost": np.inf, "IDS": {}}', _IDS_WRITTEN),
    (_I, "x__assign__mutmut_218"): ("search(k + 1, None, None, None, None, used, cost + _MISSING_COST, ids)",
                                    _EXTRA_UNREAD),
    (_I, "x__assign__mutmut_232"): ("search(k + 1, None, None, 1.0, None, used, cost + _MISSING_COST, ids)",
                                    _EXTRA_UNREAD),
    (_I, "x__assign__mutmut_253"): ("search(0, None, None, None, None, frozenset(), 0.0, {})", _EXTRA_UNREAD),
    (_I, "x__assign__mutmut_266"): ("search(0, None, None, 1.0, None, frozenset(), 0.0, {})", _EXTRA_UNREAD),
    (_I, "x__assign__mutmut_151"): ("break", "unreachable: with strict set a missing marker passes last_pt None on "
                                    "and J1's prior stands in at last_k 0 for J2 (consecutive), so the range branch "
                                    "(and its 'if strict') is never reached"),
    (_I, "x_proven_chain__mutmut_3"): ("pts = np.asarray(points, None)", _PTS_DTYPE),
    (_I, "x_proven_chain__mutmut_5"): ("pts = np.asarray(points, )", _PTS_DTYPE),
    (_I, "x_proven_chain__mutmut_15"): ("tols = np.broadcast_to(np.asarray(tol, None), (3,))", _TOL_DTYPE),
    (_I, "x_proven_chain__mutmut_17"): ("tols = np.broadcast_to(np.asarray(tol, ), (3,))", _TOL_DTYPE),
    (_I, "x_proven_chain__mutmut_97"): ("break", "there are exactly three points, so for a pair (i, j) only one k is "
                                        "not i or j: nothing after it is left to skip"),
    (_I, "x_proven_chain__mutmut_105"): ("fits.append(dict(zip(NAMES[start:start + 4], (i, j, k))))",
                                         "zip stops at the three indices: the same three names either way"),
})

# rig/calibration/_plane.py
_P = "rig/calibration/_plane.py"
_NEG = "numpy infers a dimension given as any negative size: reshape(-2, ...) is reshape(-1, ...)"
_RODRIGUES_3 = "cv2.Rodrigues takes a rotation vector of shape (3,) as it takes (3, 1)"
_NEAREST_ROTATION = ("R is only turned into rvec by cv2.Rodrigues, which keeps the rotation part (SVD) of the matrix: "
                     "one of its orthogonal columns scaled by a positive factor gives the same rvec")
_FLOAT_SUM = "tvec_board is only added to a float vector: an int or float array gives the same sum"
_NO_CIRCLES = ("unreachable: a 'circles' (symmetric) grid is refused above (orientation_unique() is False), so only "
               "'acircles' gets here")
_TVEC_FLOAT = ("the plane's tvec comes from solvePnP or plane_from_board (float64): asarray keeps it; ints would give "
               "the same values")
_SATURATE = "OpenCV saturates a colour component to the image's uint8 range: 256 is drawn as 255"
_CV_NONE = ("OpenCV takes None for that int argument as 0 / its default (font 0 = FONT_HERSHEY_SIMPLEX, thickness 1): "
            "the same pixels (checked with cv2.putText)")
_UTF8 = "codec names are case-insensitive: 'UTF-8' is the same codec as 'utf-8'"
_FIRST_HASH = "only [0] of the split is used: the text before the first '#' is the same whatever the maxsplit"
_C_FLAT = ("c is only used as c.reshape(-1, 2) (and undistort_normalized reshapes to (-1, 1, 2)): its own shape does "
           "not matter")
_C_DTYPE = ("c only goes to undistort_normalized, which converts to float64 itself (ArUco's float32 corners convert "
            "exactly)")
_SLICE_2_4 = "centre has 3 columns: centre[:, 2:4] is centre[:, 2:3]"
_MM_FLOAT = ("mm is only used in float arithmetic (centred by a float mean, stacked with float zeros, multiplied by a "
             "rotation): an int array gives the same values")
_GUESS_SHAPE = ("solvePnP takes the (3,) initial guess as (3, 1), and tvec0 is reshaped to (3,) where it is used "
                "afterwards")
_ITERATIVE = "SOLVEPNP_ITERATIVE (0) is solvePnP's default flag: None or no flag is the same solve"
_MOVED = ("moved is only used by plane_to_pixel, which hands rvec and tvec to projectPoints: (3, 1) and (3,) are the "
          "same to it")
_CHECK_FALSY = "forward() only tests check for truth: None is false like False"
_POSE_FLOAT = "forward() returns float64 point arrays: asarray without float keeps them as they are"
EQUIVALENT.update({
    (_P, 'x_board_pose__mutmut_11'): ('obj = np.asarray(object_points, np.float64).reshape(-2, 3)', _NEG),
    (_P, 'x_board_pose__mutmut_23'): ('img = np.asarray(image_points, np.float64).reshape(-2, 2)', _NEG),
    (_P, 'x_board_pose__mutmut_88'): ('rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-2, 2) - img) ** 2, axis=1))))', _NEG),
    (_P, 'x_marker_centres_px__mutmut_13'): ('c = np.asarray(corners, np.float64).reshape(-2, 4, 2)', _NEG),
    (_P, 'x_marker_centres_px__mutmut_29'): ('n = calibration.undistort_normalized(c.reshape(-2, 2)).reshape(-1, 4, 2)', _NEG),
    (_P, 'x_marker_centres_px__mutmut_32'): ('n = calibration.undistort_normalized(c.reshape(-1, 2)).reshape(-2, 4, 2)', _NEG),
    (_P, 'x_marker_centres_px__mutmut_87'): ('return px.reshape(-2, 2)', _NEG),
    (_P, 'x_check_plane__mutmut_131'): ('rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-2, 2) - centres) ** 2, axis=1))))', _NEG),
    (_P, 'x_plane_from_board__mutmut_9'): ('Rb = cv2.Rodrigues(np.asarray(rvec_board, float).reshape(3, ))[0]', _RODRIGUES_3),
    (_P, 'x_plane_from_board__mutmut_30'): ('Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 2.0]])', _NEAREST_ROTATION),
    (_P, 'x_plane_from_board__mutmut_35'): ('F = np.diag([2.0, -1.0, -1.0]) if flip_y else np.eye(3)   # a half turn about x: proper, keeps det R = +1', _NEAREST_ROTATION),
    (_P, 'x_plane_from_board__mutmut_37'): ('F = np.diag([1.0, -2.0, -1.0]) if flip_y else np.eye(3)   # a half turn about x: proper, keeps det R = +1', _NEAREST_ROTATION),
    (_P, 'x_plane_from_board__mutmut_39'): ('F = np.diag([1.0, -1.0, -2.0]) if flip_y else np.eye(3)   # a half turn about x: proper, keeps det R = +1', _NEAREST_ROTATION),
    (_P, 'x_plane_from_board__mutmut_51'): ('t = Rb @ np.array([origin_mm[0], origin_mm[1], -height_mm]) + np.asarray(tvec_board, None).reshape(3)', _FLOAT_SUM),
    (_P, 'x_plane_from_board__mutmut_53'): ('t = Rb @ np.array([origin_mm[0], origin_mm[1], -height_mm]) + np.asarray(tvec_board, ).reshape(3)', _FLOAT_SUM),
    (_P, 'x_calibrate_plane__mutmut_32'): ('if board.pattern in ("XXcirclesXX", "acircles") and board.marker_mm:', _NO_CIRCLES),
    (_P, 'x_calibrate_plane__mutmut_33'): ('if board.pattern in ("CIRCLES", "acircles") and board.marker_mm:', _NO_CIRCLES),
    (_P, 'x__plane_report__mutmut_13'): ('tvec = np.asarray(out.plane.tvec, None)', _TVEC_FLOAT),
    (_P, 'x__plane_report__mutmut_15'): ('tvec = np.asarray(out.plane.tvec, )', _TVEC_FLOAT),
    (_P, 'x_draw_plane_axes__mutmut_43'): ('cv2.arrowedLine(vis, p(o), p(x), (0, 0, 256), 2, cv2.LINE_AA, tipLength=0.15)', _SATURATE),
    (_P, 'x_draw_plane_axes__mutmut_81'): ('cv2.circle(vis, p(o), 5, (256, 0, 0), 2, cv2.LINE_AA)', _SATURATE),
    (_P, 'x_draw_plane_axes__mutmut_112'): ('cv2.putText(vis, "J1", (p(o)[0] + 6, p(o)[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (256, 0, 0), 1, cv2.LINE_AA)', _SATURATE),
    (_P, 'x_draw_plane_axes__mutmut_88'): ('cv2.putText(vis, "J1", (p(o)[0] + 6, p(o)[1] - 6), None, 0.6, (255, 0, 0), 1, cv2.LINE_AA)', _CV_NONE),
    (_P, 'x_draw_plane_axes__mutmut_91'): ('cv2.putText(vis, "J1", (p(o)[0] + 6, p(o)[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 0, 0), None, cv2.LINE_AA)', _CV_NONE),
    (_P, 'x_load_references__mutmut_20'): ('lines = raw.decode("UTF-8").splitlines()', _UTF8),
    (_P, 'x_load_references__mutmut_32'): ('line = line.split("#", )[0].strip()', _FIRST_HASH),
    (_P, 'x_load_references__mutmut_35'): ('line = line.split("#", 2)[0].strip()', _FIRST_HASH),
    (_P, 'x_marker_centres_px__mutmut_6'): ('c = np.asarray(corners, np.float64).reshape(-1, 2)', _C_FLAT),
    (_P, 'x_marker_centres_px__mutmut_7'): ('c = np.asarray(corners, np.float64).reshape(-1, 4, )', _C_FLAT),
    (_P, 'x_marker_centres_px__mutmut_27'): ('n = calibration.undistort_normalized(c.reshape(-1, )).reshape(-1, 4, 2)', _C_FLAT),
    (_P, 'x_marker_centres_px__mutmut_9'): ('c = np.asarray(corners, None).reshape(-1, 4, 2)', _C_DTYPE),
    (_P, 'x_marker_centres_px__mutmut_11'): ('c = np.asarray(corners, ).reshape(-1, 4, 2)', _C_DTYPE),
    (_P, 'x_marker_centres_px__mutmut_65'): ('rays = np.column_stack([centre[:, :2] / centre[:, 2:4], np.ones(len(centre))])', _SLICE_2_4),
    (_P, 'x_calibrate_plane_from_references__mutmut_48'): ('mm = np.array([references[i] for i, _ in found], None)', _MM_FLOAT),
    (_P, 'x_calibrate_plane_from_references__mutmut_50'): ('mm = np.array([references[i] for i, _ in found], )', _MM_FLOAT),
    (_P, 'x_check_plane__mutmut_58'): ('rvec0 = np.asarray(calibration.plane.rvec, float).reshape(3, ).copy()', _GUESS_SHAPE),
    (_P, 'x_check_plane__mutmut_69'): ('tvec0 = np.asarray(calibration.plane.tvec, float).reshape(3, ).copy()', _GUESS_SHAPE),
    (_P, 'x_check_plane__mutmut_84'): ('None)', _ITERATIVE),
    (_P, 'x_check_plane__mutmut_92'): (')', _ITERATIVE),
    (_P, 'x_check_plane__mutmut_144'): ('moved = replace(calibration, plane=PlanePose(rvec.reshape(None), tvec.reshape(3)))', _MOVED),
    (_P, 'x_check_plane__mutmut_146'): ('moved = replace(calibration, plane=PlanePose(rvec.reshape(3), tvec.reshape(None)))', _MOVED),
    (_P, 'x_check_plane__mutmut_151'): ('pose = forward(design, np.radians(np.linspace(0.0, design.theta1_end, 9)), check=None).points', _CHECK_FALSY),
    (_P, 'x_check_plane__mutmut_176'): ('true = {n: np.asarray(pose[n], None) for n in names}', _POSE_FLOAT),
    (_P, 'x_check_plane__mutmut_178'): ('true = {n: np.asarray(pose[n], ) for n in names}', _POSE_FLOAT),
})

# rig/hardware/_serial_actuator.py
_S = "rig/hardware/_serial_actuator.py"
_FLAG = "only ever tested for truth: None is false as False is"
_EPOCH = ("_epoch is only compared (!=) with a value read from it before; stepping by 2 it still only grows, so "
          "every bump still changes it")
_REOPENED = ("a port loss always takes the link down too, and the link only comes up in _handle, which stamps "
             "_last_rx_s and sets _needs_check itself: the values set at the reopen are never read")
EQUIVALENT.update({
    (_S, "xǁSerialActuatorǁ__init____mutmut_32"): ("self._tx_seq = 1",
        "docs/protocol.md fixes the +1 step only, not the first value; the first frame is HELLO, which clears the "
        "firmware's duplicate memory"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_35"): ('self._ack: Ack | None = ""',
        "read only while a command is pending, and _exchange sets it to None together with _pending"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_36"): ('self._hello: DeviceHello | None = ""',
        "read only by _handshake, which sets it to None first"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_42"): ("self._recent: deque[tuple[int, Telemetry]] = deque(maxlen=17)",
        "only the newest two frames after the move started are read: 16 or 17 kept gives the same two"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_53"): ('self._last_reopen_s = float("-INF")',
        "float() reads infinity case-insensitively: the same -inf"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_61"): (
        "self._reset_seen = None              # firmware reset seen: no position accepted until re-checked", _FLAG),
    (_S, "xǁSerialActuatorǁ__init____mutmut_64"): (
        "self._epoch = 1                       # bumped by every link loss or reset; waits abort when it moves",
        "_epoch is only compared (!=) with values read from it: its starting value does not matter"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_66"): (
        "self._checking = None                # inside the re-handshake: an unverified device is expected", _FLAG),
    (_S, "xǁSerialActuatorǁ__init____mutmut_69"): ("self._move_count = None",
        "read only once a move set _move_target_mm, and set together with it"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_70"): ("self._move_count = 1",
        "read only once a move set _move_target_mm, and set together with it"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_39"): (
        "self._count = 1                       # accepted telemetry frames so far",
        "_count is only compared (>) with earlier values of itself: its starting value does not matter"),
    (_S, "xǁSerialActuatorǁ__init____mutmut_55"): ("self._connected = self._closed = None", _FLAG),
    (_S, "xǁSerialActuatorǁ__init____mutmut_59"): (
        "self._needs_check = None             # link came back: re-handshake before trusting anything", _FLAG),
    (_S, "xǁSerialActuatorǁ__init____mutmut_65"): ('self._problem: str | None = ""',
        "the starting _problem is never read: every state that reports it (link or port down, reset, closed) sets "
        "it first, and link_problem reads it only in such a state"),
    (_S, "xǁSerialActuatorǁ_handle__mutmut_109"): ("self._count += 2",
        "_count is only compared (>) with earlier values of itself: steps of 2 order the frames the same"),
    (_S, "xǁSerialActuatorǁ_handshake__mutmut_40"): ("self._checking = None", _FLAG),
    (_S, "xǁSerialActuatorǁ_handshake__mutmut_42"): ("self._reset_seen = self._needs_check = None", _FLAG),
    (_S, "xǁSerialActuatorǁ_port_lost__mutmut_2"): ("self._port_ok = self._link_up = None", _FLAG),
    (_S, "xǁSerialActuatorǁ_check_link__mutmut_18"): ("self._link_up = None", _FLAG),
    (_S, "xǁSerialActuatorǁ_check_link__mutmut_27"): ("self._epoch += 2", _EPOCH),
    (_S, "xǁSerialActuatorǁ_port_lost__mutmut_11"): ("self._epoch += 2", _EPOCH),
    (_S, "xǁSerialActuatorǁ_on_reset__mutmut_19"): ("self._epoch += 2", _EPOCH),
    (_S, "xǁSerialActuatorǁ_reopen__mutmut_4"): ("self._last_rx_s = None", _REOPENED),
    (_S, "xǁSerialActuatorǁ_reopen__mutmut_5"): ("self._needs_check = None", _REOPENED),
    (_S, "xǁSerialActuatorǁ_reopen__mutmut_6"): ("self._needs_check = False", _REOPENED),
    (_S, "xǁSerialActuatorǁ_reader__mutmut_4"): ("got = None", "only tested as `not got`: None is false as False is"),
    (_S, "xǁSerialActuatorǁ_io__mutmut_12"): (
        "data = self._port.read(max(1, self._port.in_waiting) if (self._threaded) or True else self._port.in_waiting)",
        "without a reader thread the port's timeout is 0 (set in __init__): read(max(1, n)) returns at once with "
        "the same bytes as read(n)"),
    (_S, "xǁSerialActuatorǁ_io__mutmut_20"): ("chunks = [(self.clock.now(), data)] if (data) or True else []",
        "an empty chunk feeds the decoder nothing and counts 0 bytes; the reader of an untimed port does not pause "
        "either way (its read blocks for the timeout)"),
    (_S, "xǁSerialActuatorǁ_bytes_waiting__mutmut_4"): ('return bool(getattr(self._port, "in_waiting", None))',
        "for a port without in_waiting, bool(None) is bool(0)"),
    (_S, "xǁSerialActuatorǁwait_until_settled__mutmut_40"): (
        "and abs(t.target_mm - target) <= 0.002 for t in fresh[-2:]]",
        "targets are >= 0.5 mm (the soft limits): the difference of two such doubles is a multiple of 2**-54, "
        "which the double 0.002 (0x1.0624dd2f1a9fcp-9) is not, so < and <= never differ"),
    (_S, "xǁSerialActuatorǁmove_to__mutmut_20"): (
        'return self._latest.position_mm if self._latest is not None else float("NAN")',
        "float() reads nan case-insensitively: the same nan"),
})

# rig/sim/_actuator.py
_A = "rig/sim/_actuator.py"
_T_S = ("SimActuator's firmware is always the FirmwareTwin it built, which sets t_s in __init__ and boot(): "
        "getattr's default is never used")
EQUIVALENT.update({
    (_A, "xǁSimTransportǁ__init____mutmut_20"): ("self._vanished = None", "only ever tested for truth"),
    (_A, "xǁSimTransportǁreappear__mutmut_1"): ("self._vanished = None", "only ever tested for truth"),
    (_A, "xǁSimTransportǁ__init____mutmut_25"): ('self._silent_until_s = float("-INF")',
        "float() reads infinity case-insensitively: the same -inf"),
    (_A, "xǁSimTransportǁread__mutmut_1"): ("def read(self, size: int = 2) -> bytes:",
        "read() returns every chunk that has arrived whatever its size argument: the default is never used"),
    (_A, "xǁSimActuatorǁled_state__mutmut_6"): (
        'covered = getattr(fw, "t_s", None)     # read before the pin: every edge up to it is recorded', _T_S),
    (_A, "xǁSimActuatorǁled_state__mutmut_9"): (
        'covered = getattr(fw, "t_s", )     # read before the pin: every edge up to it is recorded', _T_S),
    (_A, "xǁSimActuatorǁled_state__mutmut_12"): (
        'covered = getattr(fw, "t_s", +math.inf)     # read before the pin: every edge up to it is recorded', _T_S),
    (_A, "xǁSimActuatorǁled_state__mutmut_26"): ("i = bisect.bisect_right(pin, (t, 3)) - 1",
        "pin levels are 0 or 1: (t, 2) and (t, 3) both sort after every edge at t, the same index"),
})

# rig/run/_compare.py
_RC = "rig/run/_compare.py"
EQUIVALENT.update({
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
